"""What the Speed and Paper pages read, off the script thread: saved benchmark and sweep results,
and a benchmark run in a background subprocess.

Nothing here calls Streamlit. A :class:`BenchJob` owns a ``complexndm bench --budget-s ... --out
<folder>`` subprocess and a thread that reads its progress lines (``[i/n] L=... mode: ...``) into
a snapshot under a lock; the Speed page's ``st.fragment(run_every=...)`` draws from
:meth:`BenchJob.snapshot` and never waits for it.

Results are looked up in the committed results the explorer ships (``$COMPLEXNDM_RESULTS_DIR``,
default :func:`explorer.shipped` ``("results")``), which are only read, and in the runs folder
(:func:`complexndm_core.runs.folder.runs_root`), where a quick benchmark writes.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from complexndm_core.common import files
from complexndm_core.sweeps import find_results
from explorer import shipped
from explorer.jobs import RUNS_ENV, runs_dir  # noqa: F401 (RUNS_ENV: callers set the runs folder through either module)

# the folder that holds the complexndm_core package: `python -m complexndm_core.cli` started there
# imports this copy of the code, installed or not
CODE_ROOT = Path(__file__).resolve().parent.parent
RESULTS_ENV = "COMPLEXNDM_RESULTS_DIR"
QUICK_BUDGET_S = 60.0                    # the Speed page's background benchmark
_PROGRESS = re.compile(r"^\[(\d+)/(\d+)\]\s*(.*)$")


def results_dir() -> Path:
    """The committed results (read only): ``$COMPLEXNDM_RESULTS_DIR``, else the shipped ``results/``."""
    env = os.environ.get(RESULTS_ENV)
    return Path(env).expanduser() if env else shipped("results")


def _read(path: Path) -> dict | None:
    try:
        obj = files.read_json(path)
    except (OSError, ValueError):        # files.CheckpointError is a ValueError
        return None
    return obj if isinstance(obj, dict) else None


def motors_summary(name: str = "recipe", results: Path | None = None) -> dict | None:
    """The committed summary of ``benchmarks/motors.py --report --name NAME`` (``<results>/motors/NAME.json``),
    or ``None`` when there is none."""
    return _read((results or results_dir()) / "motors" / f"{name}.json")


def bench_results(results: Path | None = None, made: Path | None = None) -> list[tuple[Path, dict]]:
    """Every benchmark results object (``kind == "bench"``): the committed ones in
    ``<results>/bench/*.json`` and one folder below (``results``: default :func:`results_dir`), and the
    ``bench.json`` of each folder directly in ``made`` (default the runs folder, where ``complexndm
    bench`` and the Speed page's quick benchmark write); the most complete first (most cases
    measured), then the newest."""
    committed = (results or results_dir()) / "bench"
    found = []
    for p in [*committed.glob("*.json"), *committed.glob("*/*.json"), *(made or runs_dir()).glob("*/bench.json")]:
        obj = _read(p)
        if obj and obj.get("kind") == "bench" and obj.get("results"):
            found.append((p, obj))
    return sorted(found, key=lambda t: (len(t[1]["results"]), t[0].stat().st_mtime), reverse=True)


def last_quick(made: Path | None = None) -> dict | None:
    """The newest benchmark in the runs folder (``made``) run under a budget: ``{"wall_s", "budget_s",
    "cases", "first"}`` (``first``: its first case's record, the one a budget never skips), or ``None``."""
    found = []
    for p in (made or runs_dir()).glob("*/bench.json"):
        r = _read(p)
        if r and r.get("kind") == "bench" and r.get("results") and r.get("budget_s") is not None:
            found.append((p.stat().st_mtime, r))
    if not found:
        return None
    r = max(found, key=lambda t: t[0])[1]
    return {"wall_s": r["wall_s"], "budget_s": r["budget_s"], "cases": len(r["results"]), "first": r["results"][0]}


def newest_sweep(kind: str, roots=None) -> tuple[Path, dict] | None:
    """The newest sweep results (``results.json`` of ``kind``) under ``results/sweeps`` and the runs
    folder, with at least one model; ``None`` when there is none."""
    roots = roots if roots is not None else [results_dir() / "sweeps", runs_dir()]
    for p in find_results(roots, kind):
        obj = _read(p)
        if obj and obj.get("models"):
            return p, obj
    return None


# --------------------------------------------------------------------------- a background benchmark

def bench_argv(out: Path, budget_s: float = QUICK_BUDGET_S) -> list[str]:
    """The command of a quick benchmark: ``complexndm bench --budget-s <budget> --out <out>``."""
    return [sys.executable, "-m", "complexndm_core.cli", "bench", "--budget-s", f"{budget_s:g}", "--out", str(out)]


@dataclass(frozen=True)
class BenchSnapshot:
    state: str                        # running | finished | failed
    out: str                          # the folder the benchmark writes
    done: int = 0                     # cases finished (from the [i/n] lines)
    total: int = 0                    # cases planned
    last: str = ""                    # the latest progress line
    lines: tuple = ()                 # the last few output lines
    elapsed_s: float = 0.0
    returncode: int | None = None
    results: dict | None = field(default=None)   # bench.json once finished

    @property
    def fraction(self) -> float:
        if self.state == "finished":
            return 1.0
        return min(1.0, self.done / self.total) if self.total else 0.0


def quick_folder(root: Path | None = None) -> Path:
    """A fresh folder for a quick benchmark, ``bench-quick-<time>-<random>`` in ``root`` (default the
    runs folder), where the Speed page's results picker (:func:`bench_results`) finds it afterwards."""
    base = root or runs_dir()
    base.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f"bench-quick-{time.strftime('%Y%m%d-%H%M%S')}-", dir=base))


class BenchJob:
    """One benchmark subprocess and the thread that follows its output. Thread-safe; no Streamlit."""

    def __init__(self, out: Path | None = None, argv: list[str] | None = None, budget_s: float = QUICK_BUDGET_S):
        self.out = Path(out) if out is not None else quick_folder()
        self.argv = list(argv) if argv is not None else bench_argv(self.out, budget_s)
        self._lock = threading.Lock()
        self._state, self._done, self._total, self._last = "running", 0, 0, "starting"
        self._lines: list[str] = []
        self._rc: int | None = None
        self._results: dict | None = None
        self._t0 = time.monotonic()
        self._t1: float | None = None
        self._proc: subprocess.Popen | None = None
        self._thread = threading.Thread(target=self._follow, name="bench-job", daemon=True)

    def start(self) -> "BenchJob":
        self._t0 = time.monotonic()
        self._proc = subprocess.Popen(self.argv, cwd=CODE_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      text=True, bufsize=1, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self._thread.start()
        return self

    def _follow(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        for raw in self._proc.stdout:
            line = raw.rstrip()
            if not line:
                continue
            with self._lock:
                self._lines = (self._lines + [line])[-12:]
                m = _PROGRESS.match(line)
                if m:
                    i, n, what = int(m.group(1)), int(m.group(2)), m.group(3)
                    self._total = n
                    self._done = i if ("step" in what or "skipped" in what) else i - 1
                    self._last = f"{i}/{n} {what}"
                elif line.startswith("device:") and not self._total:
                    self._last = line
        rc = self._proc.wait()
        results = _read(self.out / "bench.json") if rc == 0 else None
        with self._lock:
            self._rc, self._results, self._t1 = rc, results, time.monotonic()
            self._state = "finished" if rc == 0 and results else "failed"

    def stop(self) -> None:
        """End the subprocess (its partial results are not written)."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()

    def join(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def snapshot(self) -> BenchSnapshot:
        with self._lock:
            end = self._t1 if self._t1 is not None else time.monotonic()
            return BenchSnapshot(state=self._state, out=str(self.out), done=self._done, total=self._total,
                                 last=self._last, lines=tuple(self._lines), elapsed_s=end - self._t0,
                                 returncode=self._rc, results=self._results)


class BenchSlot:
    """At most one background benchmark per server process (they would slow each other down)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._job: BenchJob | None = None

    def current(self) -> BenchJob | None:
        with self._lock:
            return self._job

    def start(self, make=None) -> BenchJob:
        """Start a job (``make()`` builds it; default a quick benchmark) unless one is running;
        returns the running or new job."""
        with self._lock:
            if self._job is not None and self._job.snapshot().state == "running":
                return self._job
            self._job = (make or BenchJob)().start()
            return self._job
