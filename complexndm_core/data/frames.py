"""PMSM temperature data: preprocessing and windowing (paper section IV-A/B); reading and checking a CSV in ``data.reading``.

Input is the Kaggle "electric-motor-temperature" file ``measures_v2.csv`` (Kirchgässner et al.):
13 columns (``KAGGLE_COLS``), sampled at 2 Hz, temperatures in °C, rows in time order within each
``profile_id``. Preprocessing follows the paper to the letter:

1. Derived inputs ``i_s = sqrt(i_d^2 + i_q^2)`` and ``u_s = sqrt(u_d^2 + u_q^2)`` from the raw
   2 Hz columns (before any averaging or scaling).
2. Normalisation: temperatures are divided by 100 °C; every other input by its maximum absolute
   value over the whole data set (all profiles, raw 2 Hz rows). A column whose maximum absolute
   value is 0 gets the divisor 1. The divisors (``scales``, column -> float) are plain JSON and can
   be passed back in to normalise new data the same way.
3. Mean-downsampling by ``downsample`` (8: 2 Hz -> 0.25 Hz, one model step = 4 s) per profile in
   non-overlapping blocks of ``downsample`` rows. A final partial block is averaged over the rows it
   has, so no measurement is dropped and the last step of a profile is its last few seconds.

Windows have ``P + L`` steps (``prediction_length``, ``estimation_length``). A window starting at
step ``s`` of a profile gives ``y_past = y[s:s+P]`` flattened time-major to ``(P*4,)``,
``u = u[s+P:s+P+L]`` ``(L, 10)`` and ``y = y[s+P:s+P+L]`` ``(L, 4)``. Training windows start at
every step (stride 1); validation and test windows are tiled with stride ``L`` so their estimates
cover a profile in consecutive blocks (the paper's sliding-window protocol).

Windows are never materialised: each split holds its concatenated profiles ``u_all (T, 10)``,
``y_all (T, 4)`` and the window start indices; ``gather_windows`` cuts a batch out (numpy or jax).
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

# data.reading's names, which the rest of the project imports from here with the frames they check
from complexndm_core.data.reading import (
                                          KAGGLE_COLS,
                                          MAX_CSV_BYTES,
                                          DataError,
                                          DataWarning,
                                          read_csv,
                                          validate_csv_header,
                                          validate_frame,
)
from complexndm_core.model.metrics import TEMPERATURE_SCALE

INPUT_COLS = ("ambient", "coolant", "u_d", "u_q", "motor_speed", "torque", "i_d", "i_q", "i_s", "u_s")
MEASURED_COLS = INPUT_COLS[:-2]            # the inputs a sample measures; i_s and u_s are derived from them
TARGET_COLS = ("pm", "stator_yoke", "stator_tooth", "stator_winding")
TEMPERATURE_COLS = ("pm", "stator_yoke", "stator_tooth", "stator_winding", "ambient", "coolant")
SCALE_COLS = INPUT_COLS + TARGET_COLS          # every column that has a divisor


def load_frame(source: str = "synthetic", seed: int = 0) -> pd.DataFrame:
    """A validated Kaggle-format frame: ``"synthetic"`` simulates the bench
    (``pmsm_bench.simulate_bench(seed)``); anything else is a CSV path read with ``read_csv``."""
    if isinstance(source, str) and source == "synthetic":
        from complexndm_core.data.bench import simulate_bench  # lazy: optional, heavy
        return validate_frame(simulate_bench(seed=seed))
    return read_csv(source)


# --------------------------------------------------------------------------------------------
# Preprocessing
# --------------------------------------------------------------------------------------------

def input_features(measured: np.ndarray) -> np.ndarray:
    """The model's raw inputs from measured ones: ``(..., 8)`` in ``MEASURED_COLS`` order ->
    ``(..., 10)`` float64 in ``INPUT_COLS`` order, with ``i_s = sqrt(i_d^2 + i_q^2)`` and
    ``u_s = sqrt(u_d^2 + u_q^2)`` appended (of each raw sample, before any averaging or scaling)."""
    m = np.asarray(measured, np.float64)
    col = {c: m[..., i] for i, c in enumerate(MEASURED_COLS)}
    return np.concatenate([m, np.hypot(col["i_d"], col["i_q"])[..., None], np.hypot(col["u_d"], col["u_q"])[..., None]],
                          axis=-1)


def add_derived(df: pd.DataFrame) -> pd.DataFrame:
    """Copy of ``df`` with the derived inputs ``i_s`` and ``u_s`` of :func:`input_features` computed
    from its (raw, unnormalised) columns."""
    out = df.copy()
    derived = input_features(df[list(MEASURED_COLS)].to_numpy(np.float64))
    out["i_s"], out["u_s"] = derived[:, -2], derived[:, -1]
    return out


def fit_scales(df: pd.DataFrame) -> dict[str, float]:
    """Divisors of every input and target column (``SCALE_COLS``) fitted on a raw frame.

    Temperatures get 100 (°C); every other column its max absolute value over all rows of
    ``df`` (1 where that is 0). Returns a JSON-serialisable ``{column: float}``.
    """
    return _fit_scales(add_derived(validate_frame(df)))


def validate_scales(scales: Mapping[str, float]) -> dict[str, float]:
    """Check saved divisors (e.g. loaded from JSON) and return them as ``{column: float}`` over
    ``SCALE_COLS``; raises ``DataError`` for a missing column or a non-positive / non-finite value."""
    if not isinstance(scales, Mapping):
        raise DataError(f"Scale factors must be a mapping of column to divisor, got {type(scales).__name__}.")
    missing = [c for c in SCALE_COLS if c not in scales]
    if missing:
        raise DataError(f"The scale factors lack column(s) {', '.join(repr(c) for c in missing)}.")
    out = {}
    for c in SCALE_COLS:
        try:
            v = float(scales[c])
        except (TypeError, ValueError):
            v = math.nan
        if not (math.isfinite(v) and v > 0):
            raise DataError(f"The scale factor of column '{c}' must be a finite positive number (got {scales[c]!r}).")
        out[c] = v
    return out


def downsample_mean(x: np.ndarray, factor: int) -> np.ndarray:
    """Means of non-overlapping blocks of ``factor`` rows: ``(T, ...) -> (ceil(T / factor), ...)``.

    A final partial block is the mean of the rows it has.
    """
    n = x.shape[0]
    edges = np.arange(0, n, factor)
    if n == 0:
        return x[:0].astype(np.float64)
    sums = np.add.reduceat(x.astype(np.float64), edges, axis=0)
    counts = np.diff(np.append(edges, n)).astype(np.float64)
    return sums / counts.reshape((-1,) + (1,) * (x.ndim - 1))


def profile_arrays(df: pd.DataFrame, profile_id: int, scales: Mapping[str, float],
                   downsample: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """One whole profile, downsampled and normalised: ``u (T, 10)``, ``y (T, 4)``, float32,
    with ``T = ceil(rows / downsample)`` (e.g. to plot predictions over a whole profile)."""
    _check_positive_int(downsample, "downsample")
    scales = validate_scales(scales)
    if not isinstance(df, pd.DataFrame) or "profile_id" not in df.columns:
        raise DataError("The data lack the required column(s) 'profile_id'.")
    pid = _as_profile_id(profile_id)
    ids = pd.to_numeric(df["profile_id"], errors="coerce")
    rows = df.loc[(ids == pid).to_numpy()]
    if len(rows) == 0:
        raise DataError(f"Profile {pid} is not in the data.")
    frame = add_derived(validate_frame(rows))
    return _normalised_profile(*_raw_matrices(frame), np.arange(len(frame)), scales, downsample)


def to_celsius(y_norm, scales: Mapping[str, float]):
    """Normalised targets ``(..., 4)`` (``TARGET_COLS`` order) back to °C; numpy or jax in, same out."""
    scales = validate_scales(scales)
    factors = [scales[c] for c in TARGET_COLS]
    if isinstance(y_norm, jax.Array):
        xp, y = jnp, y_norm
    else:
        xp, y = np, np.asarray(y_norm)
        if not np.issubdtype(y.dtype, np.floating):
            y = y.astype(np.float64)
    if y.ndim == 0 or y.shape[-1] != len(TARGET_COLS):
        raise DataError(f"Normalised targets must have a last axis of {len(TARGET_COLS)}, got shape {tuple(y.shape)}.")
    scale = xp.asarray(factors, dtype=y.dtype).reshape((1,) * (y.ndim - 1) + (len(TARGET_COLS),))
    return y * scale


# --------------------------------------------------------------------------------------------
# Splits and windows
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Split:
    u_all: np.ndarray                         # (T, 10) float32 inputs of the split's profiles, concatenated
    y_all: np.ndarray                         # (T, 4) float32 targets, same rows
    starts: np.ndarray                        # (n,) int64 first row in u_all/y_all of each window
    profile_ids: np.ndarray                   # (n,) int64 profile of each window
    profile_slices: dict[int, tuple[int, int]]  # profile id -> [start, stop) rows in u_all

    @property
    def num_windows(self) -> int:
        """Number of windows ``n``."""
        return int(self.starts.shape[0])


@dataclass(frozen=True)
class Dataset:
    train: Split                              # stride-1 windows over the training profiles (maybe subsampled)
    val: Split                                # windows tiled with stride L over the validation profiles
    test: Split                               # windows tiled with stride L over the test profiles
    scales: dict[str, float]                  # column -> divisor used for normalisation (JSON-safe)
    prediction_length: int                    # P, past target steps of a window
    estimation_length: int                    # L, estimated steps of a window
    warnings: tuple[str, ...]                 # profiles skipped as too short, one sentence each


def window_starts(length: int, prediction_length: int, estimation_length: int, stride: int) -> np.ndarray:
    """Start steps ``0, stride, 2*stride, ...`` of every window of ``P + L`` steps that fits in a
    profile of ``length`` steps: ``(n,)`` int64 with ``n = max(0, (length - P - L) // stride + 1)``."""
    last = length - prediction_length - estimation_length
    if last < 0:
        return np.zeros((0,), np.int64)
    return np.arange(0, last + 1, stride, dtype=np.int64)


def gather_windows(u_all, y_all, starts, prediction_length: int, estimation_length: int):
    """Cut windows out of a split's concatenated arrays (numpy, or jax if any argument is a jax array).

    ``u_all (T, n_in)``, ``y_all (T, n_out)``, ``starts (B,)`` integer; ``prediction_length`` P
    and ``estimation_length`` L are Python ints (static under ``jax.jit``). Returns
    ``y_past (B, P*n_out)`` (time-major: ``[t0 targets..., t1 targets..., ...]``),
    ``u (B, L, n_in)`` and ``y (B, L, n_out)``. ``starts`` must satisfy ``start + P + L <= T``
    (numpy raises otherwise; jax clamps out-of-range indices).
    """
    xp = jnp if any(isinstance(a, jax.Array) for a in (u_all, y_all, starts)) else np
    u_all, y_all, starts = xp.asarray(u_all), xp.asarray(y_all), xp.asarray(starts)
    p, l = int(prediction_length), int(estimation_length)
    idx = starts[:, None] + xp.arange(p + l, dtype=starts.dtype)[None, :]   # (B, P+L)
    y_win = y_all[idx]                                                       # (B, P+L, n_out)
    y_past = y_win[:, :p, :].reshape(starts.shape[0], p * y_all.shape[1])
    return y_past, u_all[idx[:, p:]], y_win[:, p:, :]


def build_dataset(df: pd.DataFrame, *, prediction_length: int = 8, estimation_length: int = 128,
                  downsample: int = 8, val_profiles=(58,), test_profiles=(65, 72), num_samples: int = 0,
                  seed: int = 0, scales: Mapping[str, float] | None = None) -> Dataset:
    """Preprocess a raw Kaggle-format frame into train / validation / test splits (paper IV-A/B).

    Scales are fitted on all of ``df`` unless saved ``scales`` are given. Every profile not in
    ``val_profiles`` or ``test_profiles`` is training data. ``num_samples > 0`` keeps a random
    subset of that many training windows (``np.random.default_rng(seed)``, without replacement,
    in ascending order); with fewer windows available all are kept. A profile shorter than one
    window after downsampling is skipped with a ``DataWarning`` (also in ``Dataset.warnings``).

    Raises ``DataError`` for bad data, an absent split profile, overlapping splits, or a split
    left without windows.
    """
    p = _check_positive_int(prediction_length, "prediction_length")
    l = _check_positive_int(estimation_length, "estimation_length")
    k = _check_positive_int(downsample, "downsample")
    if not (isinstance(num_samples, (int, np.integer)) and not isinstance(num_samples, bool) and num_samples >= 0):
        raise DataError(f"num_samples must be an integer >= 0 (got {num_samples!r}).")
    val_ids = _profile_list(val_profiles, "val_profiles")
    test_ids = _profile_list(test_profiles, "test_profiles")
    overlap = sorted(set(val_ids) & set(test_ids))
    if overlap:
        raise DataError(f"Profile(s) {_ids(overlap)} cannot be both validation and test profiles.")

    frame = add_derived(validate_frame(df))
    scales = _fit_scales(frame) if scales is None else validate_scales(scales)
    rows_of = {int(pid): rows for pid, rows in frame.groupby("profile_id", sort=True).indices.items()}
    for split, ids in (("validation", val_ids), ("test", test_ids)):
        absent = [pid for pid in ids if pid not in rows_of]
        if absent:
            raise DataError(f"The {split} profile(s) {_ids(absent)} are not in the data "
                            f"(available: {_ids(sorted(rows_of), limit=20)}).")
    held_out = set(val_ids) | set(test_ids)
    train_ids = [pid for pid in sorted(rows_of) if pid not in held_out]
    if not train_ids:
        raise DataError("The training split has no profiles: every profile is a validation or test profile.")

    raw = _raw_matrices(frame)
    messages: list[str] = []
    splits = {}
    for split, ids, stride in (("training", train_ids, 1), ("validation", val_ids, l), ("test", test_ids, l)):
        splits[split] = _build_split(raw, rows_of, ids, split, scales, p, l, k, stride, messages)
    train = splits["training"]
    if 0 < num_samples < train.num_windows:
        keep = np.sort(np.random.default_rng(seed).choice(train.num_windows, size=int(num_samples), replace=False))
        train = Split(train.u_all, train.y_all, train.starts[keep], train.profile_ids[keep], train.profile_slices)
    return Dataset(train=train, val=splits["validation"], test=splits["test"], scales=scales,
                   prediction_length=p, estimation_length=l, warnings=tuple(messages))


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------

def _build_split(raw, rows_of, ids, split, scales, p, l, k, stride, messages) -> Split:
    """Concatenate the split's profiles (skipping those shorter than one window) and index windows."""
    us, ys, starts, pids, slices = [], [], [], [], {}
    offset = 0
    for pid in ids:
        u, y = _normalised_profile(*raw, rows_of[pid], scales, k)
        local = window_starts(u.shape[0], p, l, stride)
        if local.size == 0:
            msg = (f"Profile {pid} ({split} split) is skipped: {u.shape[0]} step(s) after downsampling by {k} "
                   f"are fewer than one window of {p + l} (prediction_length {p} + estimation_length {l}).")
            warnings.warn(msg, DataWarning, stacklevel=3)
            messages.append(msg)
            continue
        us.append(u)
        ys.append(y)
        starts.append(local + offset)
        pids.append(np.full(local.shape, pid, np.int64))
        slices[pid] = (offset, offset + u.shape[0])
        offset += u.shape[0]
    if not starts:
        raise DataError(f"The {split} split has no windows: each of its profiles is shorter than "
                        f"{p + l} steps ({(p + l - 1) * k + 1} raw rows) after downsampling by {k}.")
    return Split(u_all=np.concatenate(us), y_all=np.concatenate(ys), starts=np.concatenate(starts),
                 profile_ids=np.concatenate(pids), profile_slices=slices)


def _raw_matrices(frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Raw float64 ``u (N, 10)`` and ``y (N, 4)`` of a validated frame with derived columns."""
    return frame[list(INPUT_COLS)].to_numpy(np.float64), frame[list(TARGET_COLS)].to_numpy(np.float64)


def _normalised_profile(u_raw: np.ndarray, y_raw: np.ndarray, rows: np.ndarray, scales: dict[str, float],
                        downsample: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``rows`` of the raw matrices -> downsampled, normalised ``u (T, 10)``, ``y (T, 4)`` float32."""
    def block(raw, cols):
        divisors = np.asarray([scales[c] for c in cols], np.float64).reshape(1, len(cols))
        return (downsample_mean(raw[rows], downsample) / divisors).astype(np.float32)
    return block(u_raw, INPUT_COLS), block(y_raw, TARGET_COLS)


def _fit_scales(frame: pd.DataFrame) -> dict[str, float]:
    """Divisors from a validated frame that already has the derived columns."""
    out = {}
    for c in SCALE_COLS:
        if c in TEMPERATURE_COLS:
            out[c] = TEMPERATURE_SCALE
        else:
            m = float(np.max(np.abs(frame[c].to_numpy(np.float64))))
            out[c] = m if m > 0 else 1.0
    return out


def _check_positive_int(v, name: str) -> int:
    if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v > 0):
        raise DataError(f"{name} must be a positive integer (got {v!r}).")
    return int(v)


def _as_profile_id(v) -> int:
    try:
        f = float(v)
    except (TypeError, ValueError):
        f = math.nan
    if isinstance(v, bool) or not (math.isfinite(f) and f == int(f)):
        raise DataError(f"A profile id must be an integer (got {v!r}).")
    return int(f)


def _profile_list(ids, name: str) -> list[int]:
    """Profile ids as a de-duplicated list of ints, in the order given."""
    if isinstance(ids, (int, np.integer)):
        ids = (ids,)
    try:
        out = [_as_profile_id(v) for v in ids]
    except TypeError as exc:
        raise DataError(f"{name} must be a sequence of integer profile ids (got {ids!r}).") from exc
    return list(dict.fromkeys(out))


def _ids(ids, limit: int | None = None) -> str:
    ids = list(ids)
    shown = ", ".join(str(i) for i in (ids if limit is None else ids[:limit]))
    return shown + (f", ... ({len(ids)} in all)" if limit is not None and len(ids) > limit else "")
