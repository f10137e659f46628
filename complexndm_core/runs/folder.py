"""Run folders: where they live, reading one back with a clear error, and claiming one for a writer.

A run folder holds
  config.json       the Config of the run
  data.json         where the data came from, and its scale factors
  status.json       state (running / finished / stopped / interrupted / failed), message, progress
  metrics.jsonl     one JSON object per logged step or epoch, appended as training goes
  snapshots.jsonl   eigenvalue parameters (v_log, theta_log) at regular steps
  init.npz, last.npz, best.npz   parameters at initialisation, the last good step, best validation
  summary.json      test metrics, parameter count, device, wall time
  run.lock          while a process writes the folder: that process's pid (see :func:`claim_run`)
:mod:`complexndm_core.runs.writer` writes them (through :mod:`complexndm_core.common.files`, atomically);
this module reads them.
"""
from __future__ import annotations

import fcntl
import math
import os
import secrets
import shutil
import time
from pathlib import Path

import jax
import numpy as np

from complexndm_core.common.files import CheckpointError, load_params, read_json, read_jsonl
from complexndm_core.model.config import Config
from complexndm_core.model.network import init_params

LOCK_NAME = "run.lock"
RUNS_ENV = "COMPLEXNDM_RUNS_DIR"
NO_CACHE_ENV = "COMPLEXNDM_NO_COMPILE_CACHE"    # set (but to "" or "0"): no persistent compilation cache


class RunFolderError(ValueError):
    """A run folder that is in use by another process, or that already holds a run."""


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_records(path, records: list[dict], fields: dict[str, tuple[type, ...]]) -> list[dict]:
    """``records`` after checking that each has ``fields`` (name -> allowed types)."""
    for i, rec in enumerate(records):
        for name, types in fields.items():
            if not isinstance(rec.get(name), types) or isinstance(rec.get(name), bool):
                raise CheckpointError(f"{path} record {i + 1} has no valid {name!r}")
    return records


SUMMARY_KEYS = ("test_rmse_K", "test_mse_K2", "test_linf_K", "n_params")   # what readers of summary.json use


def _alive(pid) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


# --- run folders --------------------------------------------------------------------------

class Run:
    """A run folder on disk (see the module docstring for its files). ``Run(x)`` takes a path or a
    ``Run`` (then its folder), so a function given either calls ``Run(run)``."""

    def __init__(self, path):
        self.path = path.path if isinstance(path, Run) else Path(path)

    def file(self, name: str) -> Path:
        return self.path / name

    def exists(self) -> bool:
        return self.file("config.json").exists()

    def config(self) -> Config:
        d = read_json(self.file("config.json"))
        if not isinstance(d, dict):
            raise CheckpointError(f"{self.file('config.json')} is malformed: it is not a JSON object")
        try:
            return Config.from_dict(d)
        except (TypeError, ValueError) as e:
            if isinstance(e, CheckpointError):
                raise
            raise CheckpointError(f"{self.file('config.json')} holds an invalid config: {e}") from None

    def data_info(self) -> dict:
        """data.json: ``source`` ("synthetic" with ``bench_seed``/``bench_hours``, or a CSV path) and
        the scale factors; ``CheckpointError`` when it is missing or malformed."""
        path = self.file("data.json")
        info = read_json(path)
        if not isinstance(info, dict) or not isinstance(info.get("source"), str) or not info["source"]:
            raise CheckpointError(f"{path} is malformed: it needs an object with a 'source' string")
        if info["source"] == "synthetic":
            seed, hours = info.get("bench_seed", 0), info.get("bench_hours", 20.0)
            if not (isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0):
                raise CheckpointError(f"{path} is malformed: bench_seed must be an integer >= 0 (got {seed!r})")
            if not (_number(hours) and math.isfinite(hours) and hours > 0):
                raise CheckpointError(f"{path} is malformed: bench_hours must be > 0 (got {hours!r})")
        scales = info.get("scales")
        if scales is not None and not (isinstance(scales, dict) and all(
                _number(v) and math.isfinite(v) and v > 0 for v in scales.values())):
            raise CheckpointError(f"{path} is malformed: scales must map column names to positive numbers")
        return info

    def status(self) -> dict:
        """The run's status; a "running" run whose process is gone reads as "interrupted". A missing
        status file reads as state "unknown"; a malformed one raises ``CheckpointError``."""
        path = self.file("status.json")
        if not path.exists():
            return {"state": "unknown", "message": "no status file"}
        st = read_json(path)
        if not isinstance(st, dict) or not isinstance(st.get("state"), str) \
                or not isinstance(st.get("message", ""), str):
            raise CheckpointError(f"{path} is malformed: it needs an object with a 'state' string")
        if st["state"] == "running" and not _alive(st.get("pid")):
            kept = ("; the last good parameters are in last.npz" if self.file("last.npz").exists()
                    else "; no trained parameters were saved")
            st = {**st, "state": "interrupted",
                  "message": f"the training process ended before finishing (killed?){kept}"}
        return st

    def summary(self) -> dict | None:
        """summary.json (``None`` while the run has none); ``CheckpointError`` when it is malformed."""
        path = self.file("summary.json")
        if not path.exists():
            return None
        s = read_json(path)
        if not isinstance(s, dict):
            raise CheckpointError(f"{path} is malformed: it is not a JSON object")
        for k in SUMMARY_KEYS:
            if not _number(s.get(k)):
                raise CheckpointError(f"{path} is malformed: {k!r} is not a number")
        return s

    def metrics(self) -> list[dict]:
        """metrics.jsonl: step and epoch records; ``CheckpointError`` for a malformed line."""
        path = self.file("metrics.jsonl")
        recs = read_jsonl(path)
        for i, rec in enumerate(recs):
            if rec.get("kind") not in ("step", "epoch"):
                raise CheckpointError(f"{path} record {i + 1} has no valid 'kind' (step or epoch)")
        _check_records(path, [r for r in recs if r["kind"] == "step"], {"loss": (int, float)})
        _check_records(path, [r for r in recs if r["kind"] == "epoch"], {"val_rmse_K": (int, float)})
        return _check_records(path, recs, {"step": (int,), "epoch": (int,)})

    def snapshots(self) -> list[dict]:
        """snapshots.jsonl: eigenvalue parameters by step; ``CheckpointError`` for a malformed line."""
        path = self.file("snapshots.jsonl")
        recs = _check_records(path, read_jsonl(path), {"step": (int,), "v_log": (list,), "theta_log": (list,)})
        for i, rec in enumerate(recs):
            if len(rec["v_log"]) != len(rec["theta_log"]) or not all(map(_number, rec["v_log"] + rec["theta_log"])):
                raise CheckpointError(f"{path} record {i + 1}: v_log and theta_log must be equal-length number lists")
        return recs

    def check(self) -> None:
        """Read every file of the run once; ``CheckpointError`` names the first malformed one (the
        npz files are checked when loaded, by :func:`load_params`)."""
        self.config()
        self.data_info()
        self.status()
        self.summary()
        self.metrics()
        self.snapshots()

    def params(self, which: str = "best"):
        cfg = self.config()
        template = jax.eval_shape(lambda: init_params(jax.random.key(0), cfg))
        template = jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), template)
        return load_params(self.file(f"{which}.npz"), template)


def list_runs(root) -> list[Run]:
    """Run folders directly under ``root``, newest first."""
    root = Path(root)
    if not root.is_dir():
        return []
    runs = [Run(p) for p in root.iterdir() if (p / "config.json").exists()]
    return sorted(runs, key=lambda r: r.file("config.json").stat().st_mtime, reverse=True)


# --- claiming a run folder -------------------------------------------------------------------

def runs_root() -> Path:
    """The one folder for everything the CLI and the app make (runs, sweeps, grids, benchmarks), as an
    absolute path: ``$COMPLEXNDM_RUNS_DIR``, else ``$XDG_DATA_HOME/complexndm/runs``, else
    ``~/.local/share/complexndm/runs``. The default depends on no working folder, so the CLI and the
    app find the same runs wherever they start, and it is never inside the package or a checkout."""
    env = os.environ.get(RUNS_ENV)
    if env:
        return Path(env).expanduser().absolute()
    xdg = os.environ.get("XDG_DATA_HOME", "")
    data = Path(xdg).expanduser() if xdg and Path(xdg).expanduser().is_absolute() else Path.home() / ".local" / "share"
    return data / "complexndm" / "runs"


def compile_cache_dir() -> Path:
    """The folder of JAX's persistent compilation cache for the CLI and the app: ``jax-cache`` beside
    the runs folder (in :func:`runs_root`'s parent), so that it follows the runs wherever they go."""
    return runs_root().expanduser().absolute().parent / "jax-cache"


def data_cache_dir() -> Path:
    """The folder of exact copies of loaded data (``experiment.cached_frame``): ``data-cache`` beside
    the runs folder, as :func:`compile_cache_dir`."""
    return runs_root().expanduser().absolute().parent / "data-cache"


def new_run_name(prefix: str = "") -> str:
    """A fresh run folder name: local time and a random suffix, e.g. ``20250101-120000-a1b2c3``."""
    return f"{prefix}{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"


def lock_owner(path) -> int | None:
    """The pid in ``path``/run.lock, or ``None`` when there is no lock (an unreadable lock reads as pid 0)."""
    try:
        text = (Path(path) / LOCK_NAME).read_text().strip()
    except FileNotFoundError:
        return None
    except OSError:
        return 0
    return int(text) if text.isdigit() else 0


def claim_run(path, overwrite: bool = False) -> Path:
    """Claim the run folder ``path`` for this process: create it and ``run.lock`` (holding this pid)
    with an exclusive create.

    Raises ``RunFolderError`` when a live process holds the lock, or when the folder is not empty and
    ``overwrite`` is false; ``overwrite`` empties it first. A lock whose process is gone is stale and
    is replaced. Claims of one folder are serialised by an ``flock`` on the folder itself, so two
    processes never both see a stale lock and both take it.
    """
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        owner = lock_owner(path)
        if owner is not None and owner != os.getpid() and _alive(owner):
            raise RunFolderError(f"run folder {path} is in use by process {owner} (its {LOCK_NAME})")
        if owner is not None:
            (path / LOCK_NAME).unlink()      # stale: its process is gone
        entries = sorted(p.name for p in path.iterdir())
        if entries and not overwrite:
            raise RunFolderError(f"run folder {path} already holds files ({', '.join(entries[:3])}"
                                 f"{', ...' if len(entries) > 3 else ''}); give --overwrite to replace them "
                                 "or another --out")
        for p in path.iterdir():
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
        lock = os.open(path / LOCK_NAME, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        with os.fdopen(lock, "w") as f:
            f.write(f"{os.getpid()}\n")
    finally:
        os.close(fd)                          # releases the flock
    return path


def release_run(path) -> None:
    """Remove ``path``/run.lock if this process holds it."""
    if lock_owner(path) == os.getpid():
        (Path(path) / LOCK_NAME).unlink(missing_ok=True)
