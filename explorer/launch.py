"""The processes the explorer starts: each one a command of the CLI that a user could type, started
detached and watched through its files. Nothing here calls Streamlit.

:func:`launch` starts ``argv`` in a session of its own (``start_new_session``), so that a server that
stops or restarts, a page rerun or a busy browser never touches it, and leaves a record of it under
the runs folder, in :func:`jobs_dir`: ``<name>.json`` (:class:`Launch`: the command, the pid, when it
started, and what the page needs to show it) and ``<name>.log`` (its output). After a server restart
the record finds the process again; a process that failed before writing its folder still says why,
in the last line the CLI printed (:func:`last_error`). :func:`stop` sends SIGTERM, which the CLI
honours at its next safe point (a training step), keeping its checkpoints.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from complexndm_core import runs
from complexndm_core.common import files

JOBS = ".jobs"                    # the folder of launch records, in the runs folder
CLI = [sys.executable, "-m", "complexndm_core.cli"]   # `complexndm`, with the server's Python
STOP_LINE = "received: stopping"  # the CLI's line when a signal reached it (cli.signals)
ERROR_PREFIX = "complexndm: "     # the CLI's one line for an error it ends with
AGAIN_LINE = "again: exiting now"           # its line when a second signal ends it at once
SIGNAL_LINES = ("interrupted by ", "stopped by ")   # its last line when a signal ended it (cli.signals)


def jobs_dir(root: Path | None = None) -> Path:
    """Where the launch records are: ``.jobs`` in the runs folder."""
    return Path(root or runs.runs_root()) / JOBS


@dataclass(frozen=True)
class Launch:
    """The record of a started process (``<jobs>/<name>.json``)."""
    name: str                     # its name, the name of the folder it writes
    kind: str                     # "train" or "grid"
    folder: str                   # the folder it writes
    argv: list                    # the command
    pid: int
    started: float                # time.time() when it started
    log: str                      # its output
    extra: dict = field(default_factory=dict)    # what the page shows of it (its config, its viewer)


def read_launch(name: str, root: Path | None = None) -> Launch | None:
    """The record of ``name``, or ``None`` when there is none (or it cannot be read)."""
    try:
        d = files.read_json(jobs_dir(root) / f"{name}.json")
        return Launch(**d)
    except (files.CheckpointError, OSError, TypeError):
        return None


def _reap(proc: subprocess.Popen) -> None:
    proc.wait()            # so that an ended child is never a zombie that reads as alive


def spawn(argv: list[str], log: Path, cwd: Path | None = None) -> subprocess.Popen:
    """Start ``argv`` detached: in its own session, stdin closed, stdout and stderr to ``log``."""
    with open(log, "wb") as out:
        return subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True, close_fds=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
                                cwd=cwd)


def launch(folder: Path, kind: str, argv: list[str], *, extra: dict | None = None) -> Launch:
    """Start ``argv``, the command that writes ``folder`` (a folder of the runs folder), detached: in
    its own session, stdin closed, stdout and stderr to ``<name>.log``. Writes its record and returns it."""
    folder = Path(folder)
    name, where = folder.name, jobs_dir(folder.parent)
    where.mkdir(parents=True, exist_ok=True)
    log = where / f"{name}.log"
    proc = spawn(argv, log, cwd=where)
    threading.Thread(target=_reap, args=(proc,), name=f"reap-{name}", daemon=True).start()
    rec = Launch(name=name, kind=kind, folder=str(folder), argv=list(argv), pid=proc.pid, started=time.time(),
                 log=str(log), extra=dict(extra or {}))
    files.write_json(where / f"{name}.json", asdict(rec))
    return rec


def running(rec: Launch) -> bool:
    """Whether the process of ``rec`` still runs (and is that process, not another with its pid)."""
    try:
        os.kill(rec.pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return False
    cmdline = Path(f"/proc/{rec.pid}/cmdline")
    if cmdline.parent.parent.is_dir() and Path("/proc/self").exists():
        try:
            text = cmdline.read_bytes()
        except OSError:
            return False
        return text.rstrip(b"\0").split(b"\0") == [a.encode() for a in rec.argv]
    return runs.lock_owner(rec.folder) in (rec.pid, None)       # elsewhere: the folder's claim


def stop(rec: Launch) -> bool:
    """Ask the process of ``rec`` to stop (SIGTERM), and record that it was asked (:func:`stop_asked`);
    ``False`` when it no longer runs."""
    if not running(rec):
        return False
    _stop_file(rec).touch()
    try:
        os.kill(rec.pid, signal.SIGTERM)
    except ProcessLookupError:
        return False
    return True


def _stop_file(rec: Launch) -> Path:
    return Path(rec.log).with_suffix(".stop")


def _tail(log: Path | str, size: int = 8192) -> str:
    try:
        with open(log, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - size))
            return f.read().decode("utf-8", errors="replace")
    except OSError:
        return ""


def log_tail(rec: Launch, size: int = 8192) -> str:
    """The last ``size`` bytes of the process's output (empty when there is none)."""
    return _tail(rec.log, size)


def _cli_line(log: Path | str) -> str | None:
    """The CLI's last line of its own in ``log`` (``complexndm: ...``, its prefix dropped) but the
    signal notes."""
    for line in reversed(_tail(log).splitlines()):
        if line.startswith(ERROR_PREFIX) and STOP_LINE not in line and AGAIN_LINE not in line:
            return line[len(ERROR_PREFIX):]
    return None


def _last_line(rec: Launch) -> str | None:
    return _cli_line(rec.log)


def log_error(log: Path | str) -> str | None:
    """The CLI's last error line in the output ``log`` (``complexndm: error: ...``, its prefix
    dropped), or ``None``."""
    text = _cli_line(log)
    return text[len("error: "):] if text is not None and text.startswith("error: ") else text


def last_error(rec: Launch) -> str | None:
    """The CLI's last error line of the process of ``rec`` (:func:`log_error`), or ``None``."""
    return log_error(rec.log)


def stop_asked(rec: Launch) -> bool:
    """Whether a stop was asked (:func:`stop`) or the process said it received a stop signal."""
    return _stop_file(rec).exists() or STOP_LINE in log_tail(rec)


def outcome(rec: Launch) -> tuple[str, str | None]:
    """How the ended process of ``rec`` ended: ``("stopped", line)`` when a stop signal ended it (a stop
    was asked, and its last line is the interruption or there is none), else ``("failed", line)``;
    ``line`` is its last line (:func:`last_error`), ``None`` when it printed none."""
    text = _last_line(rec)
    signal_ended = text is None or text.startswith(SIGNAL_LINES)
    return ("stopped" if stop_asked(rec) and signal_ended else "failed"), last_error(rec)


def launches(kind: str, root: Path | None = None) -> list[Launch]:
    """Every record of ``kind``, newest first."""
    out = []
    where = jobs_dir(root)
    if where.is_dir():
        for p in where.glob("*.json"):
            rec = read_launch(p.stem, root)
            if rec is not None and rec.kind == kind:
                out.append(rec)
    return sorted(out, key=lambda r: r.started, reverse=True)
