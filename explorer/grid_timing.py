"""How fast this machine trains a grid now: ``complexndm grid --time-step`` (the first chunk's step,
compiled and timed as the trainer calls it) run in a process of its own before Start, and the factor
by which a grid's estimate scales a reference measured at another time. Nothing here calls Streamlit.

A machine shared with others can run the same step at half the speed an hour later, so a grid's
time measured once (the class preset's committed record, or a grid finished in this runs folder)
says little about the next one by itself. Each reference keeps the step timed just before it ran;
the estimate multiplies the reference's time by the step timed now over that one
(:func:`speed_factor`). The page times the step when the user asks (it takes both cores for about
15 s, which would slow a run training meanwhile); a timing is reused for :data:`FRESH_S` seconds.
"""
from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path

from complexndm_core.common import files
from complexndm_core.sweeps import grid as sgrid
from explorer import launch

FOLDER = ".step-timings"          # the timings, in the runs folder
FRESH_S = 600.0                   # a timing older than this is taken again
KIND = "grid-step"                # what `complexndm grid --time-step` writes


def first_chunk_models(spec: sgrid.GridSpec) -> int:
    """Models of the first chunk ``spec`` trains: the shape whose step is timed."""
    return spec.chunks()[0][1]


def timing_path(root: Path, spec: sgrid.GridSpec) -> Path:
    """Where the timing of ``spec``'s first chunk goes: one file per budget, regime and chunk size."""
    return Path(root) / FOLDER / f"{spec.budget}-{spec.regimes[0]}-{first_chunk_models(spec)}.json"


def read_timing(path: Path, now: float | None = None, fresh_s: float = FRESH_S) -> dict | None:
    """The timing in ``path`` when it is one and at most ``fresh_s`` old, else ``None``."""
    try:
        t = files.read_json(Path(path))
    except (OSError, ValueError):
        return None
    if not (isinstance(t, dict) and t.get("kind") == KIND and t.get("step_ms", 0) > 0 and t.get("models")):
        return None
    age = (time.time() if now is None else now) - float(t.get("time", 0.0))
    return t if 0.0 <= age <= fresh_s else None


def speed_factor(now: dict | None, then: dict | None) -> float | None:
    """How much longer a step takes now than when a reference ran: ``now["step_ms"]`` over the step of
    ``then`` at the same number of models (``then["step_ms"]`` times ``now["models"] / then["models"]``
    where now has more; a CPU runs fewer models at about the same time a step, as
    ``grid_jobs.estimate_s`` assumes). ``None`` unless both are timings."""
    if not (now and then and now.get("step_ms") and then.get("step_ms") and now.get("models") and then.get("models")):
        return None
    return float(now["step_ms"]) / (float(then["step_ms"]) * max(1.0, now["models"] / then["models"]))


def timing_text(now: dict | None, then: dict | None) -> str:
    """One clause for the estimate: how the step timed now compares with the reference's."""
    factor = speed_factor(now, then)
    if factor is None:
        return ""
    return (f"scaled by {factor:.2f}: a step of {now['models']} models takes {now['step_ms']:.1f} ms on this machine "
            f"now, against {then['step_ms']:.1f} ms when the reference ran")


class StepTimings:
    """The timing processes this server started, one at a time (held in ``st.cache_resource``).
    Thread-safe: sessions share it."""

    def __init__(self):
        self._procs: dict[str, subprocess.Popen] = {}
        self._failed: dict[str, tuple[float, str]] = {}
        self._lock = threading.Lock()

    def get(self, path: Path, argv: list[str] | None = None, again: bool = False) -> tuple[dict | None, str]:
        """``(timing, state)``: the fresh timing in ``path`` and ``"ready"``; else ``None`` and
        ``"failed: <the CLI's error line>"`` for :data:`FRESH_S` after its process failed (or
        ended without writing it), ``"timing"`` while its process runs, or, with none of these, ``""``
        without ``argv``; with ``argv`` (the command that writes ``path``), ``"timing"``: while another
        timing runs (one at a time, so that two never slow each other; this one starts on a later
        call), or from its process started now. ``again`` (with ``argv``) starts a new timing over a
        fresh or failed one."""
        path = Path(path)
        key = str(path)
        with self._lock:
            proc = self._procs.get(key)
            if proc is not None and proc.poll() is None:
                return None, "timing"
            timing = read_timing(path)
            if proc is not None:
                del self._procs[key]
                if timing is None:
                    self._failed[key] = (time.time(), (launch.log_error(path.with_suffix(".log"))
                                                       or f"it exited with code {proc.returncode}")
                                         if proc.returncode else "it ended without writing a timing")
            if timing is not None and not (again and argv):
                return timing, "ready"
            failed = self._failed.get(key)
            if failed and time.time() - failed[0] < FRESH_S and not (again and argv):
                return None, f"failed: {failed[1]}"
            if argv is None:
                return None, ""
            if any(p.poll() is None for p in self._procs.values()):
                return None, "timing"
            path.parent.mkdir(parents=True, exist_ok=True)
            self._failed.pop(key, None)
            path.unlink(missing_ok=True)
            self._procs[key] = launch.spawn(argv, path.with_suffix(".log"))
            return None, "timing"

