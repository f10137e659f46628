"""Run folders: atomic JSON/npz writes, append-only logs, checkpoints loaded without pickle.

A run folder holds
  config.json       the Config of the run
  data.json         where the data came from, and its scale factors
  status.json       state (running / finished / stopped / failed), message, progress
  metrics.jsonl     one JSON object per logged step or epoch, appended as training goes
  snapshots.jsonl   eigenvalue parameters (v_log, theta_log) at regular steps
  init.npz, last.npz, best.npz   parameters at initialisation, the last good step, best validation
  summary.json      test metrics, parameter count, device, wall time
Whole files are written to a temporary name and renamed, so a killed run never leaves a corrupt
one; readers of the append-only logs skip an incomplete last line.
"""
from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path

import jax
import numpy as np

from complexndm_core.config import Config
from complexndm_core.model import init_params


class CheckpointError(ValueError):
    """A checkpoint or run file that is missing, malformed, or does not fit the config."""


def atomic_write_stream(path: str | os.PathLike, source, chunk: int = 1 << 20) -> Path:
    """Copy a readable binary file-like ``source`` (or ``bytes``) to ``path`` atomically: a temporary
    name in the same folder, fsync, then rename; nothing is left behind on failure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            if isinstance(source, (bytes, bytearray, memoryview)):
                f.write(source)
            else:
                if hasattr(source, "seek"):
                    source.seek(0)
                while block := source.read(chunk):
                    f.write(block)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    atomic_write_stream(path, data)


def write_json(path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True, allow_nan=True) + "\n").encode())


def read_json(path) -> dict:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path} does not exist") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"{path} is not valid JSON ({e.msg if hasattr(e, 'msg') else e})") from None


def append_jsonl(path, obj) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(obj, allow_nan=True) + "\n")


def read_jsonl(path) -> list[dict]:
    """Every complete record of an append-only log (a truncated last line is skipped)."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


# --- parameters -----------------------------------------------------------------------

def flatten_params(params) -> dict[str, np.ndarray]:
    """``{"f0/hidden/0/w": array, ...}`` for a nested dict/list pytree of arrays."""
    flat = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        key = "/".join(str(getattr(k, "key", getattr(k, "idx", k))) for k in path)
        flat[key] = np.asarray(leaf)
    return flat


def save_params(path, params) -> None:
    buf = io.BytesIO()
    np.savez(buf, **flatten_params(params))
    atomic_write_bytes(path, buf.getvalue())


def load_params(path, template):
    """Load parameters saved by :func:`save_params` into the structure of ``template``.

    Raises ``CheckpointError`` naming the problem when the file is missing, not an npz, or its
    arrays do not match the template's names, shapes or dtypes.
    """
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as e:  # zipfile.BadZipFile, ValueError, OSError, EOFError ...
        raise CheckpointError(f"checkpoint {path} is corrupt or not an npz file ({type(e).__name__})") from None
    want = flatten_params(template)
    missing = sorted(set(want) - set(arrays))
    extra = sorted(set(arrays) - set(want))
    if missing or extra:
        raise CheckpointError(f"checkpoint {path} does not match the model: "
                              f"missing {missing[:3]}{'...' if len(missing) > 3 else ''}, "
                              f"unexpected {extra[:3]}{'...' if len(extra) > 3 else ''}")
    for k, ref in want.items():
        if arrays[k].shape != ref.shape or arrays[k].dtype != ref.dtype:
            raise CheckpointError(f"checkpoint {path}: {k} has shape {arrays[k].shape} {arrays[k].dtype}, "
                                  f"the config needs {ref.shape} {ref.dtype}")
        if not np.all(np.isfinite(arrays[k])):
            raise CheckpointError(f"checkpoint {path}: {k} holds NaN or inf values")
    leaves_with_path = jax.tree_util.tree_flatten_with_path(template)
    keys = ["/".join(str(getattr(p, "key", getattr(p, "idx", p))) for p in path_) for path_, _ in leaves_with_path[0]]
    return jax.tree_util.tree_unflatten(leaves_with_path[1], [jax.numpy.asarray(arrays[k]) for k in keys])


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
    """A run folder on disk (see the module docstring for its files)."""

    def __init__(self, path):
        self.path = Path(path)

    def file(self, name: str) -> Path:
        return self.path / name

    def exists(self) -> bool:
        return self.file("config.json").exists()

    def config(self) -> Config:
        try:
            return Config.from_dict(read_json(self.file("config.json")))
        except (TypeError, ValueError) as e:
            if isinstance(e, CheckpointError):
                raise
            raise CheckpointError(f"{self.file('config.json')} holds an invalid config: {e}") from None

    def data_info(self) -> dict:
        return read_json(self.file("data.json"))

    def status(self) -> dict:
        """The run's status; a "running" run whose process is gone reads as "interrupted"."""
        try:
            st = read_json(self.file("status.json"))
        except CheckpointError:
            return {"state": "unknown", "message": "no status file"}
        if st.get("state") == "running" and not _alive(st.get("pid")):
            st = {**st, "state": "interrupted",
                  "message": "the training process ended before finishing (killed?); "
                             "the last good parameters are in last.npz"}
        return st

    def summary(self) -> dict | None:
        try:
            return read_json(self.file("summary.json"))
        except CheckpointError:
            return None

    def metrics(self) -> list[dict]:
        return read_jsonl(self.file("metrics.jsonl"))

    def snapshots(self) -> list[dict]:
        return read_jsonl(self.file("snapshots.jsonl"))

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
