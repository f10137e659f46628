"""What the Deploy page runs off the script thread: an export of a run (``complexndm export`` in a
subprocess) and a replay of a recorded profile through an export's files, sample by sample, at a chosen
speed-up.

Nothing here calls Streamlit. Each job owns a thread (the export's follows its subprocess) and keeps its
progress under a lock; the page's
``st.fragment(run_every=...)`` draws from :meth:`snapshot` and never waits. A replay advances its
:class:`~complexndm_core.deploy.replay.ProfileReplay` by the samples the elapsed time allows, so a
redraw shows the steps estimated so far without running anything again.
"""
from __future__ import annotations

import io
import os
import subprocess
import sys
import threading
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from complexndm_core.common.text import one_line
from complexndm_core.deploy.export import MODEL_FILE, load_export, read_model_json
from complexndm_core.deploy.replay import ProfileReplay, recording
from explorer.bench_jobs import CODE_ROOT

EXPORTS_DIR = "exports"                  # a run's exports made on the Deploy page: <run>/exports/<format>-<checkpoint>
SPEEDUPS = (100, 1_000, 10_000, 100_000)  # times real time (a model step of 4 s at 1,000x: 4 ms)
TICK_S = 0.02                            # how often a replay catches up with the clock
MAX_CHUNK = 800                          # samples fed at most between two looks at the clock (under the lock)


def export_folder(run_dir, fmt: str, which: str) -> Path:
    """Where the page exports a run's ``which`` parameters as ``fmt``."""
    return Path(run_dir) / EXPORTS_DIR / f"{fmt}-{which}"


def find_exports(run_dir) -> list[Path]:
    """Export folders (with a ``model.json``) of a run, newest first."""
    found = [p.parent for p in (Path(run_dir) / EXPORTS_DIR).glob(f"*/{MODEL_FILE}")]
    return sorted(found, key=lambda p: (p / MODEL_FILE).stat().st_mtime, reverse=True)


def export_zip(folder) -> bytes:
    """The files of an export (its programs, the StableHLO text, ``model.json``) as one zip archive."""
    folder = Path(folder)
    info = read_model_json(folder)
    names = list(info["files"].values()) + [MODEL_FILE]
    names += [p.name for p in sorted(folder.glob("*.mlir"))]
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name in names:
            z.write(folder / name, f"{folder.name}/{name}")
    return buf.getvalue()


def export_argv(run_dir, fmt: str, which: str, out) -> list[str]:
    """The command of an export: ``complexndm export RUN --format F --out DIR --which W``."""
    return [sys.executable, "-m", "complexndm_core.cli", "export", str(run_dir), "--format", fmt, "--out", str(out),
            "--which", which]


@dataclass(frozen=True)
class ExportSnapshot:
    state: str                 # running | done | failed
    message: str               # the last progress line, or the failure's sentence
    result: dict | None        # model.json's content once written (also after a failed verification)
    elapsed_s: float


class ExportJob:
    """``complexndm export`` in a subprocess (its verification replays thousands of samples in Python,
    which a busy server's threads would slow down), and the thread that follows its output."""

    def __init__(self, run_dir, fmt: str, which: str, out):
        self.out = Path(out)
        self._lock = threading.Lock()
        self._state, self._message, self._result = "running", "starting", None
        self._t0, self._t1, self._wall0 = time.perf_counter(), None, time.time() - 1.0
        self._proc = subprocess.Popen(export_argv(run_dir, fmt, which, out), cwd=CODE_ROOT, stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True, bufsize=1,
                                      env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self._thread = threading.Thread(target=self._follow, name="deploy-export", daemon=True)
        self._thread.start()

    def _follow(self) -> None:
        last = ""
        for raw in self._proc.stdout:
            line = raw.strip()
            if line:
                last = line
                with self._lock:
                    self._message = line.removesuffix(" ...")
        rc = self._proc.wait()
        try:
            result = read_model_json(self.out) if (self.out / MODEL_FILE).stat().st_mtime >= self._wall0 else None
        except (OSError, ValueError):
            result = None
        with self._lock:
            self._state = "done" if rc == 0 else "failed"
            self._message = "exported and verified" if rc == 0 else last.removeprefix("complexndm: error: ")
            self._result, self._t1 = result, time.perf_counter()

    def snapshot(self) -> ExportSnapshot:
        with self._lock:
            end = self._t1 if self._t1 is not None else time.perf_counter()
            return ExportSnapshot(self._state, self._message, self._result, end - self._t0)

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)


@dataclass(frozen=True)
class ReplaySnapshot:
    state: str                 # running | done | stopped | failed
    message: str               # the failure's sentence, else ""
    profile_id: int
    step_s: float              # seconds of one model step
    steps: int                 # model steps estimated so far (the profile's first P are the start's)
    total: int                 # model steps of the profile
    estimates: np.ndarray      # (T, 4) °C, NaN where not estimated (yet)
    measured: np.ndarray       # (T, 4) °C
    elapsed_s: float           # wall time since the start
    speedup: float | None      # times real time asked for; None: as fast as it goes


class ReplayJob:
    """A profile replayed through an export's files in a thread, ``speedup`` times faster than the
    sensor's real time (``None``: as fast as the files run)."""

    def __init__(self, folder, frame, profile_id: int, anchor: str = "measured", speedup: float | None = 1_000):
        self.folder, self.profile_id, self.speedup = Path(folder), int(profile_id), speedup
        self._lock, self._stop = threading.Lock(), threading.Event()
        self._state, self._message, self._replay = "running", "", None
        self._t0, self._t1 = time.perf_counter(), None
        self._thread = threading.Thread(target=self._work, args=(frame, anchor), name="deploy-replay", daemon=True)
        self._thread.start()

    def _work(self, frame, anchor: str) -> None:
        try:
            observer, _ = load_export(self.folder)
            run = ProfileReplay(observer, recording(frame, self.profile_id), anchor)
            self._replay, period = run, observer.spec.sample_period_s
            t0 = time.perf_counter()
            while not run.done and not self._stop.is_set():
                due = len(run.rec.measured) if self.speedup is None else \
                    run.P * run.ds + int((time.perf_counter() - t0) * self.speedup / period)
                with self._lock:
                    run.advance(min(MAX_CHUNK, max(0, due - run.row)))
                time.sleep(TICK_S if run.row >= due else 0)
            state, message = ("stopped" if self._stop.is_set() and not run.done else "done"), ""
        except Exception as e:    # every failure is the job's one sentence on the page
            state, message = "failed", one_line(e)
        with self._lock:
            self._state, self._message, self._t1 = state, message, time.perf_counter()

    def stop(self) -> None:
        self._stop.set()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)

    def snapshot(self) -> ReplaySnapshot:
        with self._lock:
            run = self._replay
            end = self._t1 if self._t1 is not None else time.perf_counter()
            if run is None:
                empty = np.zeros((0, 4))
                return ReplaySnapshot(self._state, self._message, self.profile_id, 0.0, 0, 0, empty, empty,
                                      end - self._t0, self.speedup)
            return ReplaySnapshot(self._state, self._message, self.profile_id, run.step_s,
                                  run.steps_done, len(run.measured), run.estimates.copy(), run.measured,
                                  end - self._t0, self.speedup)
