"""Files written whole or appended to, read back with a clear error: atomic writes, JSON, JSON lines, and
pytrees of arrays as ``.npz`` (loaded without pickle, checked against a template).

A whole file goes to a temporary name in the same folder, is synced and renamed, so a killed writer never
leaves a corrupt one; readers of an append-only log skip an incomplete last line.
"""
from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path

import jax
import numpy as np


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


def append_jsonl(path, *objs) -> None:
    """Append each of ``objs`` as one line of JSON, in one write."""
    with open(path, "a") as f:
        f.write("".join(json.dumps(obj, allow_nan=True) + "\n" for obj in objs))


def read_jsonl(path) -> list[dict]:
    """Every record of an append-only log, each a JSON object. An incomplete last line (a writer
    caught mid-line) is skipped; any other line that is not a JSON object raises ``CheckpointError``."""
    path = Path(path)
    if not path.exists():
        return []
    try:
        lines = path.read_text().splitlines()
    except UnicodeDecodeError:
        raise CheckpointError(f"{path} is not a text file") from None
    out = []
    for i, line in enumerate(lines):
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                continue
            raise CheckpointError(f"{path} line {i + 1} is not valid JSON") from None
        if not isinstance(rec, dict):
            raise CheckpointError(f"{path} line {i + 1} is not a JSON object")
        out.append(rec)
    return out


class JsonlTail:
    """Reads an append-only JSON-lines file a little at a time: each :meth:`read` returns the records
    appended since the last one, never an incomplete last line (a writer caught mid-line)."""

    def __init__(self, path):
        self.path, self._pos, self._ino, self._lines = Path(path), 0, None, 0

    def read(self) -> tuple[list[dict], bool]:
        """``(records, restarted)``: the complete records appended since the last read; ``restarted``
        when the file is new, was replaced or truncated (the records then start from its first line,
        and the caller drops what it kept). A missing file has no records. A line that is not a JSON
        object raises ``CheckpointError``."""
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            restarted = self._ino is not None
            self._pos, self._ino, self._lines = 0, None, 0
            return [], restarted
        restarted = st.st_ino != self._ino or st.st_size < self._pos
        if restarted:
            self._pos, self._ino, self._lines = 0, st.st_ino, 0
        if st.st_size <= self._pos:
            return [], restarted
        with open(self.path, "rb") as f:
            f.seek(self._pos)
            data = f.read(st.st_size - self._pos)
        end = data.rfind(b"\n") + 1
        out = []
        for n, line in enumerate(data[:end].decode("utf-8", errors="replace").splitlines(), start=self._lines + 1):
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                raise CheckpointError(f"{self.path} line {n} is not valid JSON") from None
            if not isinstance(rec, dict):
                raise CheckpointError(f"{self.path} line {n} is not a JSON object")
            out.append(rec)
        self._pos, self._lines = self._pos + end, self._lines + len(out)
        return out, restarted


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
    return jax.tree_util.tree_unflatten(leaves_with_path[1], [jax.device_put(arrays[k]) for k in keys])   # no compile
