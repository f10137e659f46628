"""Training runs of the explorer, and its served Rerun recordings. Nothing here calls Streamlit.

A run the Train page starts is ``complexndm train`` with the form's values as flags
(:func:`train_argv`), a process of its own (:func:`launch.launch`): the run is the CLI's exactly, and
no page rerun, reload or server restart can slow, crash or end it. The page draws a run from its
folder, as any reader of a run folder may: :class:`RunWatch` reads ``status.json``, and what was
appended to ``metrics.jsonl`` and ``snapshots.jsonl`` since it last looked, into a
:class:`JobSnapshot`. :class:`JobRegistry` (held by ``st.cache_resource``) keeps one watch per run
folder, so every session and every rerun shares it; a run started from a terminal, or before the
server restarted, is watched the same way.
"""
from __future__ import annotations

import math
import re
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from complexndm_core import runs
from complexndm_core.cli.flags import config_flags
from complexndm_core.common import files
from complexndm_core.common.hosts import MAX_UPLOAD_MB
from complexndm_core.common.series import thin, thin_index
from complexndm_core.model.config import Config
from complexndm_core.readouts.diagnostics import eigenvalues_np
from complexndm_core.rerun import serve as rerun_serve
from explorer import launch

RUNS_ENV = runs.RUNS_ENV
MAX_UPLOAD_BYTES = MAX_UPLOAD_MB << 20
TERMINAL = ("finished", "stopped", "failed", "interrupted")
PHASES = ("compiling", "training", "evaluating")       # status.json's messages while a run trains
MAX_TRAIL = 120                            # snapshots kept for the eigenvalue trails
STEP_KEYS = ("loss", "l_inf", "l_smth", "lr")
_RUN_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,127}")       # fullmatch: "$" would allow a newline


def runs_dir() -> Path:
    """The runs folder, the CLI's: :func:`complexndm_core.runs.folder.runs_root`."""
    return runs.runs_root()


def new_run_id() -> str:
    """A fresh run folder name: local time and a short random id, e.g. ``20250101-120000-a1b2c3``."""
    return runs.new_run_name()


def run_path(run_id: str, root: Path | None = None) -> Path:
    """The folder of ``run_id`` directly under the runs folder; ``ValueError`` for a name that is not
    a plain folder name (it may come from the URL)."""
    if not isinstance(run_id, str) or not _RUN_ID.fullmatch(run_id) or run_id in (".", ".."):
        raise ValueError(f"{run_id!r} is not a run name")
    return (root or runs_dir()) / run_id


def save_upload(source, dest: Path, chunk: int = 1 << 20) -> Path:
    """Copy a file-like upload to ``dest`` atomically (a temporary name in the same folder, then renamed)."""
    return files.atomic_write_stream(dest, source, chunk)


def upload_path(run_id: str, root: Path | None = None) -> Path:
    """Where the Train page keeps a CSV uploaded for run ``run_id``: beside the run's launch record
    (the run folder is the CLI's to create), named after the run."""
    return launch.jobs_dir(root or runs_dir()) / f"{run_id}.csv"


def train_argv(folder: Path, config: Config, data_info: dict, *, rerun: str | None = None) -> list[str]:
    """``complexndm train`` writing ``folder`` with exactly ``config`` (the paper recipe keeps every
    value the flags give) on the data of ``data_info`` (``experiment.data_info_for``'s record),
    logging live to the Rerun viewer ``rerun`` when given."""
    argv = [*launch.CLI, "train", "--out", str(folder), "--recipe", "paper", "--no-progress"]
    if data_info["source"] == "synthetic":
        argv += ["--data", "synthetic", "--bench-seed", str(int(data_info.get("bench_seed", 0))),
                 "--bench-hours", repr(float(data_info.get("bench_hours", 20.0)))]
    else:
        argv += ["--data", str(data_info["source"])]
    if rerun:
        argv += ["--rerun", rerun]
    return argv + config_flags(config)


# --------------------------------------------------------------------------- what a page draws

@dataclass(frozen=True)
class JobSnapshot:
    """The state of a training run at one moment, for drawing (copies)."""
    run_id: str
    run_dir: str
    state: str                          # starting | loading | compiling | training | evaluating | finished | stopped | failed | interrupted
    message: str = ""                   # what is happening, or the one-line cause of a failure
    epoch: int = 0                      # epochs done (the one in progress while training)
    epochs: int = 0                     # epochs asked for
    step: int = 0                       # training steps done
    total_steps: int = 0
    elapsed_s: float = 0.0              # since the run started
    eta_s: float | None = None          # remaining training time, from the step rate seen
    info: dict = field(default_factory=dict)          # mode, device, batch_size, n_params, compile_s, ...
    steps: dict = field(default_factory=dict)         # "step", "loss", "l_inf", "l_smth", "lr": numpy (k,)
    val: dict = field(default_factory=dict)           # "epoch", "step", "val_rmse_K": numpy (e,)
    eig_init: np.ndarray | None = None                # complex (n_state,) at step 0
    eig_latest: np.ndarray | None = None              # complex (n_state,) at the last snapshot
    eig_step: int = 0                                 # its step
    eig_trail: np.ndarray | None = None               # complex (S, n_state) snapshots (thinned)
    summary: dict | None = None
    config: Config | None = None                      # the run's (its launch record's before config.json)
    stop_requested: bool = False
    live: bool = False                                # its process still runs
    rerun_url: str | None = None                      # the embedded Rerun viewer of a live recording

    @property
    def done(self) -> bool:
        return self.state in TERMINAL

    @property
    def fraction(self) -> float:
        if self.state == "finished":
            return 1.0
        return min(1.0, self.step / self.total_steps) if self.total_steps else 0.0


class _Series:
    """Step and epoch records, and eigenvalue snapshots, as they are appended to a run's files."""

    def __init__(self, folder: Path):
        self.metrics = files.JsonlTail(folder / "metrics.jsonl")
        self.snapshots = files.JsonlTail(folder / "snapshots.jsonl")
        self.steps: dict[str, list] = {k: [] for k in ("step",) + STEP_KEYS}
        self.val: dict[str, list] = {"epoch": [], "step": [], "val_rmse_K": []}
        self.eig: list[np.ndarray] = []
        self.eig_step = 0

    def read(self) -> None:
        new, restarted = self.metrics.read()
        if restarted:
            self.steps = {k: [] for k in self.steps}
            self.val = {k: [] for k in self.val}
        for r in new:
            if r.get("kind") == "step":
                self.steps["step"].append(float(r.get("step", math.nan)))
                for k in STEP_KEYS:
                    self.steps[k].append(float(r.get(k, math.nan)))
            elif r.get("kind") == "epoch":
                for k in self.val:
                    self.val[k].append(float(r.get(k, math.nan)))
        snaps, restarted = self.snapshots.read()
        if restarted:
            self.eig = []
        for s in snaps:
            self.eig.append(eigenvalues_np(s["v_log"], s["theta_log"]))
            self.eig_step = int(s.get("step", 0))


class RunWatch:
    """A run folder, read as it is written (``status.json``, ``metrics.jsonl``, ``snapshots.jsonl``,
    ``summary.json``), with the launch record of the process that writes it when the explorer
    started it. Thread-safe: sessions share it."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self._lock = threading.Lock()
        self._series = _Series(self.folder)
        self._seen: tuple[float, int] | None = None        # (time, step) when training was first seen
        self._config: Config | None = None

    def snapshot(self, max_points: int = 600) -> JobSnapshot | None:
        """The run now; ``None`` when there is neither its folder nor its launch record.
        ``CheckpointError`` when one of its files is malformed."""
        rec = launch.read_launch(self.folder.name, self.folder.parent)
        run = runs.Run(self.folder)
        if rec is None and not run.path.is_dir():
            return None
        with self._lock:
            self._series.read()
            state, message, status = _state(run, rec)
            return self._snapshot(run, rec, state, message, status, max_points)

    def _snapshot(self, run, rec, state, message, status, max_points) -> JobSnapshot:
        s, now = self._series, time.time()
        n = len(s.steps["step"])
        idx = thin_index(n, max_points)
        steps = {k: np.asarray(v, np.float64)[idx] if n else np.zeros(0) for k, v in s.steps.items()}
        step = int(s.steps["step"][-1]) if n else int(status.get("step", 0))
        total = int(status.get("total_steps", 0))
        config = self._run_config(run, rec)
        started = rec.started if rec else _mtime(run.file("config.json"))
        return JobSnapshot(
            run_id=self.folder.name, run_dir=str(self.folder), state=state, message=message,
            epoch=int(s.val["epoch"][-1]) if s.val["epoch"] and state not in PHASES else int(status.get("epoch", 0)),
            epochs=config.epochs if config else 0, step=step, total_steps=total,
            elapsed_s=max(0.0, now - started) if started else 0.0, eta_s=self._eta(state, step, total, now),
            info=_info(status), steps=steps, val={k: np.asarray(v, np.float64) for k, v in s.val.items()},
            eig_init=s.eig[0] if s.eig else None, eig_latest=s.eig[-1] if s.eig else None, eig_step=s.eig_step,
            eig_trail=np.stack(thin(s.eig, MAX_TRAIL)) if s.eig else None,
            summary=run.summary() if state in TERMINAL else None, config=config,
            stop_requested=bool(rec and launch.stop_asked(rec)), live=bool(rec and launch.running(rec)),
            rerun_url=(rec.extra.get("viewer_url") if rec else None))

    def _run_config(self, run, rec) -> Config | None:
        if self._config is None:
            try:
                self._config = run.config() if run.exists() else (
                    Config.from_dict(rec.extra["config"]) if rec and "config" in rec.extra else None)
            except (files.CheckpointError, ValueError, TypeError):
                return None
        return self._config

    def _eta(self, state: str, step: int, total: int, now: float) -> float | None:
        """Remaining seconds from the steps seen per second since training was first seen."""
        if state != "training" or not total:
            self._seen = None
            return None
        if self._seen is None or step < self._seen[1]:
            self._seen = (now, step)
            return None
        t0, s0 = self._seen
        return (now - t0) / (step - s0) * max(total - step, 0) if step > s0 and now > t0 else None


def _mtime(path: Path) -> float | None:
    try:
        return path.stat().st_mtime
    except OSError:
        return None


def _info(status: dict) -> dict:
    info = {k: status[k] for k in ("mode", "batch_size", "n_params", "compile_s", "total_steps") if k in status}
    if isinstance(status.get("device"), dict):
        info["device"], info["platform"] = status["device"].get("name"), status["device"].get("platform")
    return info


def _state(run: runs.Run, rec: launch.Launch | None) -> tuple[str, str, dict]:
    """``(state, message, status.json)`` of a run: its status, or before it has one its process's."""
    alive = bool(rec and launch.running(rec))
    if not run.file("status.json").exists():
        if alive:
            return ("loading", "loading the data", {}) if run.path.is_dir() else \
                ("starting", "starting the training process", {})
        if rec is None:
            return "unknown", "no status file", {}
        ended, why = launch.outcome(rec)
        return ended, why or ("stopped before the run started" if ended == "stopped"
                              else "the training process ended before it wrote its run folder"), {}
    status = run.status()                 # a "running" run whose process is gone reads "interrupted"
    state, message = status["state"], status.get("message", "")
    if state == "running":
        return (message if message in PHASES else "loading"), _phase_text(message, status), status
    if state == "interrupted" and rec is not None and not alive:
        ended, why = launch.outcome(rec)
        if ended == "stopped":                                    # Stop, before the first step
            return "stopped", message, status
        if why:
            return "failed", why, status                          # the CLI said why in its last line
    return state, message, status


def _phase_text(message: str, status: dict) -> str:
    if message == "compiling":
        dev = status.get("device", {}).get("name", "the device") if isinstance(status.get("device"), dict) else ""
        return (f"JIT-compiling the training step (batch {status.get('batch_size')}, mode {status.get('mode')}) "
                f"on {dev}")
    return {"training": "training", "evaluating": "evaluating the test profiles"}.get(message, "loading the data")


class JobRegistry:
    """The explorer's view of training runs (held in ``st.cache_resource``): one :class:`RunWatch` per
    run folder, shared by every session, and the runs this process started."""

    def __init__(self, limit: int = 32):
        self._watches: "OrderedDict[str, RunWatch]" = OrderedDict()
        self._lock, self.limit = threading.Lock(), limit

    def watch(self, folder) -> RunWatch:
        key = str(Path(folder).resolve())
        with self._lock:
            if key not in self._watches:
                self._watches[key] = RunWatch(Path(folder))
            self._watches.move_to_end(key)
            while len(self._watches) > self.limit:
                self._watches.popitem(last=False)
            return self._watches[key]

    def start(self, folder: Path, config: Config, data_info: dict, *, viewer_url: str | None = None,
              rerun: str | None = None) -> launch.Launch:
        """Start ``complexndm train`` on a new run folder (:func:`train_argv`); ``ValueError`` when the
        folder or its launch record already exists."""
        folder = Path(folder)
        if folder.exists() or launch.read_launch(folder.name, folder.parent) is not None:
            raise ValueError(f"run {folder.name} already exists")
        return launch.launch(folder, "train", train_argv(folder, config, data_info, rerun=rerun),
                             extra={"config": config.to_dict(), "data": dict(data_info), "viewer_url": viewer_url})

    def snapshot(self, folder, max_points: int = 600) -> JobSnapshot | None:
        return self.watch(folder).snapshot(max_points)

    def stop(self, folder) -> bool:
        """Send the run's process SIGTERM (it ends after its current step); ``False`` when it has ended."""
        rec = launch.read_launch(Path(folder).name, Path(folder).parent)
        return bool(rec and launch.stop(rec))


def snapshot_from_run(run_dir: Path, max_points: int = 600) -> JobSnapshot | None:
    """A run folder's state read once from its files (a fresh :class:`RunWatch`)."""
    return RunWatch(Path(run_dir)).snapshot(max_points)


# --------------------------------------------------------------------------- served Rerun recordings

class ViewerRegistry:
    """Rerun web viewers kept alive across Streamlit reruns, keyed by what they show: a recording
    served with its viewer (:meth:`serve`), or a relay that a training process sends to (:meth:`relay`).

    Both are processes on 127.0.0.1 (``rerun_serve``); this holds at most ``limit`` of them, and
    stops the least recently used one first.
    """

    def __init__(self, limit: int = 3):
        self.limit = limit
        self._served: "OrderedDict[str, tuple[Callable[[], None], Any]]" = OrderedDict()
        self._lock = threading.Lock()

    def url(self, key: str) -> Any:
        with self._lock:
            if key in self._served:
                self._served.move_to_end(key)
                return self._served[key][1]
            return None

    def _keep(self, key: str, stop: Callable[[], None], url: Any) -> Any:
        self._served[key] = (stop, url)
        while len(self._served) > self.limit:
            _, (old, _) = self._served.popitem(last=False)
            old()
        return url

    def serve(self, key: str, build: Callable[[], Any]) -> str:
        """The viewer URL for ``key``, serving ``build()`` (the recording content) the first time."""
        with self._lock:
            if key in self._served:
                self._served.move_to_end(key)
                return self._served[key][1]
            rec, url = rerun_serve.serve_recording(build())
            return self._keep(key, lambda: rerun_serve.stop_serving(rec), url)

    def relay(self, key: str) -> tuple[str, str]:
        """``(grpc_url, page_url)`` of a relay for ``key`` (``rerun_serve.start_relay``), started the first time."""
        with self._lock:
            if key in self._served:
                self._served.move_to_end(key)
                return self._served[key][1]
            proc, grpc_url, page = rerun_serve.start_relay()
            return self._keep(key, lambda: rerun_serve.stop_process(proc), (grpc_url, page))

    def stop(self, key: str) -> None:
        with self._lock:
            item = self._served.pop(key, None)
        if item is not None:
            item[0]()

    def stop_all(self) -> None:
        for key in list(self._served):
            self.stop(key)
