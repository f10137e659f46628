"""Long work of the explorer, off the script thread: training jobs and served Rerun recordings.

Nothing here calls Streamlit. A :class:`TrainJob` owns a thread that loads the data and calls
``complexndm_core.training.loop.train`` with a callback that keeps the latest progress under a lock; the
page's ``st.fragment(run_every=...)`` draws from :meth:`TrainJob.snapshot`. The Train page keeps
jobs in a :class:`JobRegistry` (held by ``st.cache_resource``), keyed by run folder, so a browser
reload, another page or another session finds a run again. A run folder without a job in this
process (the server restarted, or the CLI trained it) is read back by :func:`snapshot_from_run`.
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
from complexndm_core.common import files
from complexndm_core.common.hosts import MAX_UPLOAD_MB
from complexndm_core.common.series import thin, thin_index
from complexndm_core.common.text import one_line
from complexndm_core.data.bench import DEFAULT_BENCH_HOURS
from complexndm_core.data.frames import DataError
from complexndm_core.model.config import Config
from complexndm_core.readouts import anatomy
from complexndm_core.readouts.diagnostics import eigenvalues_np
from complexndm_core.readouts.experiment import cached_frame, prepare_data
from complexndm_core.rerun import live as rerun_live, log as rerun_log, serve as rerun_serve
from complexndm_core.training import recipe
from complexndm_core.training.loop import TrainingError, train

RUNS_ENV = runs.RUNS_ENV
MAX_UPLOAD_BYTES = MAX_UPLOAD_MB << 20
UPLOAD_NAME = "data.csv"                   # an uploaded CSV is saved in its run folder under this name
TERMINAL = ("finished", "stopped", "failed", "interrupted")
MAX_TRAIL = 120                            # snapshots kept for the eigenvalue trails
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


# --------------------------------------------------------------------------- presets

BENCH_DEFAULT = {"bench_seed": 0, "bench_hours": DEFAULT_BENCH_HOURS}


@dataclass(frozen=True)
class Preset:
    fields: dict          # the config fields it sets (Config()'s, the paper's Table IV, otherwise)
    learn: bool           # the learn recipe plans every field it leaves (recipe.plan on its data's windows)
    bench: dict           # bench_seed and bench_hours of its data


LEARN_PRESET = "Learn (the learn recipe, 5 epochs)"
TABLE_IV_PRESET = "Table IV (the paper's setup)"
QUICK_PRESET = "Quick (CPU-sized, 3 epochs at L = 64)"
TINY_PRESET = "Tiny (test, seconds)"
PRESETS: dict[str, Preset] = {
    LEARN_PRESET: Preset({}, True, BENCH_DEFAULT),            # the CLI's default run: `complexndm train`
    TABLE_IV_PRESET: Preset({}, False, BENCH_DEFAULT),
    QUICK_PRESET: Preset({"epochs": 3, "num_samples": 10_000, "estimation_length": 64}, True, BENCH_DEFAULT),
    # serial: at this size lax.scan compiles in about half the fused step's time and steps as fast,
    # and compiling is most of a tiny run (docs/devices.md)
    TINY_PRESET: Preset({"epochs": 1, "batch_size": 64, "num_samples": 256, "estimation_length": 16, "n_state": 8,
                         "hidden_size": 8, "snapshot_every": 2, "mode": "serial"}, False,
                        {"bench_seed": 0, "bench_hours": 12.0}),
}
DEFAULT_PRESET = LEARN_PRESET


def preset_config(name: str, n_windows: Callable[[Config], int]) -> Config:
    """The config of preset ``name``: its fields over ``Config()``, and for a learn preset the rest
    planned by the learn recipe (``recipe.plan``) on ``n_windows(config)`` training windows, the
    count its bench gives that config."""
    preset = PRESETS[name]
    config = Config().replace(**preset.fields)
    if not preset.learn:
        return config
    return recipe.plan(config, n_windows(config), "learn", user_set=preset.fields).config


# --------------------------------------------------------------------------- what a page draws

@dataclass(frozen=True)
class JobSnapshot:
    """The state of a training run at one moment, for drawing (copies, never shared with the thread)."""
    run_id: str
    run_dir: str
    state: str                          # queued | loading | compiling | training | evaluating | finished | stopped | failed | interrupted
    message: str = ""                   # what is happening, or the one-line cause of a failure
    epoch: int = 0                      # epochs done (the one in progress while training)
    epochs: int = 0                     # epochs asked for
    step: int = 0                       # training steps done
    total_steps: int = 0
    elapsed_s: float = 0.0              # since the job started
    train_elapsed_s: float = 0.0        # since the first training step could run (after the compile)
    eta_s: float | None = None          # remaining training time, from the mean step rate so far
    info: dict = field(default_factory=dict)          # mode, device, batch_size, n_params, compile_s, ...
    steps: dict = field(default_factory=dict)         # "step", "loss", "l_inf", "l_smth", "lr": numpy (k,)
    val: dict = field(default_factory=dict)           # "epoch", "step", "val_rmse_K": numpy (e,)
    eig_init: np.ndarray | None = None                # complex (n_state,) at step 0
    eig_latest: np.ndarray | None = None              # complex (n_state,) at the last snapshot
    eig_step: int = 0                                 # its step
    eig_trail: np.ndarray | None = None               # complex (S, n_state) snapshots (thinned)
    summary: dict | None = None
    stop_requested: bool = False
    live: bool = False                                # a thread of this process is working on it
    rerun_url: str | None = None                      # the embedded Rerun viewer of a live recording

    @property
    def done(self) -> bool:
        return self.state in TERMINAL

    @property
    def fraction(self) -> float:
        if self.state == "finished":
            return 1.0
        return min(1.0, self.step / self.total_steps) if self.total_steps else 0.0


STEP_KEYS = ("loss", "l_inf", "l_smth", "lr")


class _Progress:
    """What the callback collects; guarded by the job's lock."""

    def __init__(self):
        self.state, self.message = "queued", "waiting to start"
        self.info: dict = {}
        self.epoch = self.step = 0
        self.t_train: float | None = None
        self.steps: dict[str, list] = {k: [] for k in ("step",) + STEP_KEYS}
        self.val: dict[str, list] = {"epoch": [], "step": [], "val_rmse_K": []}
        self.eig_init = self.eig_latest = None
        self.eig_step = 0
        self.trail: list[np.ndarray] = []
        self.summary = None


class BackgroundJob:
    """Work that runs ``_main`` in a daemon thread named ``name``; ``stop`` sets the flag ``_main`` polls.
    A job never calls Streamlit; subclasses guard their shared fields with ``_lock``.

    ``folder``: the run folder the job writes. Its caller claims it (``runs.claim_run``) before the
    job starts; the job releases the claim when its thread ends, however it ends."""

    def __init__(self, name: str, folder: Path | None = None):
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._t0 = time.monotonic()
        self._folder = folder
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self):
        self._t0 = time.monotonic()
        self._thread.start()
        return self

    def stop(self) -> None:
        """Ask the work to end cleanly at its next check of the flag."""
        self._stop.set()

    def is_alive(self) -> bool:
        return self._thread.is_alive()

    def join(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self) -> None:
        try:
            self._main()
        finally:
            if self._folder is not None:
                runs.release_run(self._folder)

    def _main(self) -> None:
        raise NotImplementedError


class TrainJob(BackgroundJob):
    """One training run in a background thread. Never calls Streamlit; every method is thread-safe.

    ``data_info`` is what ``experiment.data_info_for`` returns (the bench, or a CSV path).
    """

    def __init__(self, run_dir: Path, config: Config, data_info: dict, *,
                 prepare: Callable | None = None, train_fn: Callable | None = None, rerun: bool = False):
        self.run_dir = Path(run_dir)
        self.run_id = self.run_dir.name
        self.config = config
        self.data_info = dict(data_info)
        self._prepare, self._train = prepare, train_fn          # for tests: stand-ins of the core calls
        self._p = _Progress()
        self.rerun = rerun                                      # log live to an embedded Rerun viewer
        self._rec = None                                        # its stream: alive as long as the job
        self._rerun_url: str | None = None
        super().__init__(f"train-{self.run_id}", self.run_dir)

    def stop(self) -> None:
        """Ask the run to end cleanly: the core finishes the current step, keeps the last checkpoint
        and writes status 'stopped'."""
        super().stop()

    # ---- the thread
    def _set(self, **kw) -> None:
        with self._lock:
            for k, v in kw.items():
                setattr(self._p, k, v)

    def _main(self) -> None:
        try:
            self._set(state="loading", message=("simulating the bench" if self.data_info.get("source") == "synthetic"
                                                else "reading the CSV"))
            prepare = self._prepare or _prepare_data
            t0 = time.perf_counter()
            dataset = prepare(self.config, self.data_info)
            load_s = time.perf_counter() - t0
            if self._stop.is_set():
                self._fail_early("stopped", "stopped by the user before training started")
                return
            train_fn = self._train or _train
            callbacks = [_JobCallback(self)] + ([self._live_logger(dataset)] if self.rerun else [])
            train_fn(self.config, dataset, run_dir=self.run_dir, callbacks=callbacks, progress=False,
                     data_info={**self.data_info, "load_s": load_s})     # data.json: what estimates read
            del dataset
            status = runs.Run(self.run_dir).status()
            state = status.get("state") if status.get("state") in TERMINAL else "finished"
            if state == "finished" and runs.Run(self.run_dir).file("best.npz").exists():
                self._save_anatomy()
            with self._lock:
                self._p.state = state
                self._p.message = status.get("message") or state
        except TrainingError as e:                # NaN / inf loss: train() wrote status 'failed'
            self._set(state="failed", message=one_line(e))
        except (DataError, ValueError, files.CheckpointError, OSError) as e:
            self._fail_early("failed", one_line(e))
        except Exception as e:  # noqa: BLE001 - a job never dies silently
            self._fail_early("failed", f"{type(e).__name__}: {one_line(e)}")

    def _save_anatomy(self) -> None:
        """Where the run errs, saved in its folder (``anatomy.after_training``) so that the page opens
        on it at once; a failure leaves the page to compute it."""
        self._set(message="saving where the run errs")
        try:
            anatomy.after_training(self.run_dir)
        except (DataError, ValueError, OSError):
            pass

    def _live_logger(self, dataset) -> rerun_live.LiveTrainingLogger:
        """A live recording served on 127.0.0.1 with its web viewer (``rerun_serve.serve_stream``)."""
        self._set(message="starting the Rerun viewer")
        rec = rerun_log.new_stream()
        url = rerun_serve.serve_stream(rec, blueprint=rerun_live.live_blueprint())
        with self._lock:
            self._rec, self._rerun_url = rec, url
        return rerun_live.LiveTrainingLogger(rec, self.config, rerun_live.validation_window(dataset.val, self.config),
                                             dataset.scales)

    def _fail_early(self, state: str, message: str) -> None:
        """End the job with ``state``; write status.json unless train() already did."""
        with self._lock:
            self._p.state, self._p.message = state, message
        run = runs.Run(self.run_dir)
        if run.status().get("state") not in TERMINAL:
            try:
                runs.write_status(run.path, state, message)
            except OSError:
                pass

    # ---- what pages read
    def snapshot(self, max_points: int = 600) -> JobSnapshot:
        """A copy of the progress; step series thinned to at most ``max_points`` points."""
        now = time.monotonic()
        with self._lock:
            p = self._p
            n = len(p.steps["step"])
            idx = thin_index(n, max_points)
            steps = {k: np.asarray(v, np.float64)[idx] if n else np.zeros(0) for k, v in p.steps.items()}
            val = {k: np.asarray(v, np.float64) for k, v in p.val.items()}
            total = int(p.info.get("total_steps", 0))
            train_elapsed = (now - p.t_train) if p.t_train is not None else 0.0
            eta = None
            if p.state == "training" and p.step > 0 and total:
                eta = train_elapsed / p.step * max(total - p.step, 0)
            trail = np.stack(thin(p.trail, MAX_TRAIL)) if p.trail else None
            return JobSnapshot(
                run_id=self.run_id, run_dir=str(self.run_dir), state=p.state, message=p.message,
                epoch=p.epoch, epochs=self.config.epochs, step=p.step, total_steps=total,
                elapsed_s=now - self._t0, train_elapsed_s=train_elapsed, eta_s=eta, info=dict(p.info),
                steps=steps, val=val, eig_init=p.eig_init, eig_latest=p.eig_latest, eig_step=p.eig_step,
                eig_trail=trail, summary=dict(p.summary) if p.summary else None,
                stop_requested=self._stop.is_set(), live=self._thread.is_alive(), rerun_url=self._rerun_url)


def _prepare_data(config, info):
    return prepare_data(config, info, frame=cached_frame(info, runs.data_cache_dir()))


def _train(*args, **kwargs):
    return train(*args, **kwargs)


class _JobCallback:
    """The core's training callback (duck-typed ``train.Callback``): stores progress in its job."""

    def __init__(self, job: TrainJob):
        self.job = job

    def on_phase(self, phase: str, info: dict) -> None:
        cfg = self.job.config
        text = {"compiling": f"JIT-compiling the training step (batch {info.get('batch_size')}, "
                             f"{cfg.estimation_length} steps, mode {info.get('mode')}) on "
                             f"{info.get('device', {}).get('name', 'the device')}",
                "training": "training", "evaluating": "evaluating the test profiles"}.get(phase, phase)
        with self.job._lock:
            p = self.job._p
            p.state, p.message = phase, text
            p.info.update({k: v for k, v in info.items() if k != "device"})
            if "device" in info:
                p.info["device"] = info["device"].get("name")
                p.info["platform"] = info["device"].get("platform")
            if phase == "training":
                p.t_train = time.monotonic()

    def on_step(self, record: dict) -> None:
        with self.job._lock:
            p = self.job._p
            p.step, p.epoch = int(record["step"]), int(record["epoch"])
            p.steps["step"].append(float(record["step"]))
            for k in STEP_KEYS:
                p.steps[k].append(float(record.get(k, math.nan)))

    def on_epoch(self, record: dict) -> None:
        with self.job._lock:
            p = self.job._p
            for k in ("epoch", "step", "val_rmse_K"):
                p.val[k].append(float(record[k]))

    def on_snapshot(self, snap: dict) -> None:
        lam = eigenvalues_np(snap["v_log"], snap["theta_log"])
        with self.job._lock:
            p = self.job._p
            if p.eig_init is None:
                p.eig_init = lam
            p.eig_latest, p.eig_step = lam, int(snap["step"])
            p.trail.append(lam)

    def on_end(self, summary: dict) -> None:
        with self.job._lock:
            self.job._p.summary = dict(summary)

    def should_stop(self) -> bool:
        return self.job._stop.is_set()


def snapshot_from_run(run_dir: Path, max_points: int = 600) -> JobSnapshot | None:
    """A run folder's progress read from its files (no job of this process): status.json,
    metrics.jsonl, snapshots.jsonl and summary.json. ``None`` when the folder does not exist."""
    run = runs.Run(run_dir)
    if not run.path.is_dir():
        return None
    status = run.status()                  # a "running" run whose process is gone reads "interrupted"
    state = status.get("state", "unknown")
    message = status.get("message", "")
    if state == "running":
        state = str(status.get("message") or "training")
        message = f"running in another process (pid {status.get('pid', '?')})"
    metrics = run.metrics()
    steps = thin([r for r in metrics if r.get("kind") == "step"], max_points)
    vals = [r for r in metrics if r.get("kind") == "epoch"]
    snaps = run.snapshots()
    lams = [eigenvalues_np(s["v_log"], s["theta_log"]) for s in thin(snaps, MAX_TRAIL)] if snaps else []
    try:
        epochs = run.config().epochs if run.exists() else 0
    except files.CheckpointError:
        epochs = 0
    return JobSnapshot(
        run_id=run.path.name, run_dir=str(run.path), state=state, message=message,
        epoch=int(status.get("epoch", vals[-1]["epoch"] if vals else 0)), epochs=epochs,
        step=int(status.get("step", steps[-1]["step"] if steps else 0)),
        total_steps=int(status.get("total_steps", 0)),
        info={k: status[k] for k in ("mode", "batch_size", "n_params", "compile_s", "total_steps") if k in status},
        steps={k: np.asarray([r.get(k, math.nan) for r in steps], np.float64) for k in ("step",) + STEP_KEYS},
        val={k: np.asarray([r[k] for r in vals], np.float64) for k in ("epoch", "step", "val_rmse_K")},
        eig_init=lams[0] if lams else None, eig_latest=lams[-1] if lams else None,
        eig_step=int(snaps[-1]["step"]) if snaps else 0, eig_trail=np.stack(lams) if lams else None,
        summary=run.summary(), live=False)


class JobRegistry:
    """Training jobs of this server process, keyed by run folder (held in ``st.cache_resource``)."""

    def __init__(self):
        self._jobs: dict[str, TrainJob] = {}
        self._lock = threading.Lock()

    @staticmethod
    def _key(run_dir) -> str:
        return str(Path(run_dir).resolve())

    def start(self, run_dir: Path, config: Config, data_info: dict, **kw) -> TrainJob:
        """Start a job on a new run folder; ``ValueError`` when a job already owns that folder."""
        key = self._key(run_dir)
        with self._lock:
            if key in self._jobs:
                raise ValueError(f"run {Path(run_dir).name} already has a job")
            job = TrainJob(Path(run_dir), config, data_info, **kw)
            self._jobs[key] = job
        return job.start()

    def get(self, run_dir) -> TrainJob | None:
        with self._lock:
            return self._jobs.get(self._key(run_dir))

    def live(self) -> list[TrainJob]:
        with self._lock:
            return [j for j in self._jobs.values() if j.is_alive()]

    def snapshot(self, run_dir, max_points: int = 600) -> JobSnapshot | None:
        """The job's snapshot, or the run folder's when this process has no job for it."""
        job = self.get(run_dir)
        return job.snapshot(max_points) if job is not None else snapshot_from_run(Path(run_dir), max_points)


# --------------------------------------------------------------------------- served Rerun recordings

class ViewerRegistry:
    """Recordings served to an embedded Rerun web viewer, kept alive across Streamlit reruns.

    ``rerun_serve.serve_recording`` starts a gRPC server and a web-viewer process on 127.0.0.1 that
    live as long as their ``RecordingStream``; this holds the streams (at most ``limit``, the least
    recently used one is stopped first), keyed by what the recording shows.
    """

    def __init__(self, limit: int = 3):
        self.limit = limit
        self._served: "OrderedDict[str, tuple[Any, str]]" = OrderedDict()
        self._lock = threading.Lock()

    def url(self, key: str) -> str | None:
        with self._lock:
            if key in self._served:
                self._served.move_to_end(key)
                return self._served[key][1]
            return None

    def serve(self, key: str, build: Callable[[], Any]) -> str:
        """The viewer URL for ``key``, serving ``build()`` (the recording content) the first time."""
        with self._lock:
            if key in self._served:
                self._served.move_to_end(key)
                return self._served[key][1]
            rec, url = rerun_serve.serve_recording(build())
            self._served[key] = (rec, url)
            while len(self._served) > self.limit:
                _, (old, _) = self._served.popitem(last=False)
                rerun_serve.stop_serving(old)
            return url

    def stop(self, key: str) -> None:
        with self._lock:
            item = self._served.pop(key, None)
        if item is not None:
            rerun_serve.stop_serving(item[0])

    def stop_all(self) -> None:
        for key in list(self._served):
            self.stop(key)
