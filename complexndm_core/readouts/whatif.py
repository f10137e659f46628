"""Drive-cycle what-if: a trained model's four temperatures over a cycle the user makes up.

A cycle comes in one of two CSV forms (:func:`read_cycle` tells them apart by their columns):

- **segments**: one row per segment with :data:`SEGMENT_COLS` (``duration_s`` s, ``motor_speed`` rpm,
  ``torque`` Nm, ``coolant`` and ``ambient`` °C), each held for its duration at 2 Hz. The control
  inputs the model needs come from the bench's motor model (``pmsm_bench``): the dq currents from
  MTPA or field weakening (E3)-(E4), the voltages from the dq equations (E2) with the winding
  resistance at the bench's winding temperature (E5), the torque from the currents (E1).
- **recorded**: 2 Hz rows in the Kaggle columns (at least :data:`RECORDED_COLS`; the four
  temperatures are optional and, when present, are the cycle's measurements).

The model's ``f0`` needs ``P`` past temperatures: the start temperature of each target is held for
the ``P`` steps before the cycle. The cycle is then covered by the windows of the Predictions page
(stride ``L``, one end-aligned window for a remainder); each window starts from the estimator's own
estimates of the ``P`` steps before it (the first from the held start), so nothing measured is
used after the start. Persistence and the linear baseline run the same way on their own estimates.
With ``anchor=True`` a recorded cycle's windows start from its measured temperatures instead, which
is exactly the Predictions page's protocol.

On the bench, :func:`bench_truth` gives the true temperatures of the same cycle from the same start
(the thermal network (E9)-(E12) driven by the cycle's currents, speed, coolant and ambient), so the
extrapolation error is known. :func:`range_warnings` names each input that leaves the range of the
training profiles, and :func:`first_crossing` gives when a temperature reaches a limit.
"""
from __future__ import annotations

import io
import os
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from complexndm_core.common.files import atomic_write_bytes
from complexndm_core.data import bench
from complexndm_core.data.baselines import LinearModel, ewma, linear_features
from complexndm_core.data.frames import (
    INPUT_COLS,
    TARGET_COLS,
    DataError,
    add_derived,
    downsample_mean,
    profile_arrays,
    to_celsius,
)
from complexndm_core.model.config import Config
from complexndm_core.model.metrics import error_metrics
from complexndm_core.model.network import apply_model
from complexndm_core.readouts.diagnostics import profile_window_starts
from complexndm_core.readouts.experiment import load_run, run_linear
from complexndm_core.runs.folder import Run

SEGMENT_COLS = ("duration_s", "motor_speed", "torque", "coolant", "ambient")
RECORDED_COLS = ("u_q", "u_d", "i_d", "i_q", "motor_speed", "torque", "coolant", "ambient")
MAX_CYCLE_HOURS = 24.0           # longest cycle accepted, h
RANGE_TOLERANCE = 0.01           # share of a training range a cycle may exceed it by without a warning
ESTIMATORS = ("complexNDM", "linear", "persistence")
UNITS = {"ambient": "°C", "coolant": "°C", "u_d": "V", "u_q": "V", "motor_speed": "rpm", "torque": "Nm",
         "i_d": "A", "i_q": "A", "i_s": "A", "u_s": "V", **{t: "°C" for t in TARGET_COLS}}
EXAMPLE_SEGMENTS = pd.DataFrame(   # a warm-up, a long climb at high load, a short peak, a cool-down
    {"duration_s": [600.0, 1800.0, 300.0, 1200.0], "motor_speed": [1500.0, 3000.0, 1200.0, 0.0],
     "torque": [60.0, 140.0, 230.0, 0.0], "coolant": [40.0, 45.0, 45.0, 40.0],
     "ambient": [24.0, 24.0, 24.0, 24.0]}, columns=list(SEGMENT_COLS))


class CycleError(DataError):
    """A drive cycle that cannot be run; the message is one sentence naming the cause."""


@dataclass(frozen=True)
class Cycle:
    """A drive cycle as 2 Hz rows, before any temperature is known."""
    kind: str                       # "segments" or "recorded"
    inputs: pd.DataFrame            # (N, len(RECORDED_COLS)) float64 rows; for segments u_d, u_q at 20 °C
    measured: np.ndarray | None     # (N, 4) °C measured temperatures of a recorded cycle, else None
    segments: pd.DataFrame | None   # the segment table of a segment cycle

    @property
    def hours(self) -> float:
        return len(self.inputs) * bench.SAMPLE_PERIOD_S / 3600.0


# --------------------------------------------------------------------------- reading a cycle

def read_cycle(source, params: bench.BenchParams | None = None) -> Cycle:
    """A cycle from a CSV path, a file-like object or a ``DataFrame`` (see the module docstring).

    Raises :class:`CycleError` with one sentence: an unreadable file, a missing column, a missing
    (NaN) or non-numeric value, a non-positive duration, a speed or torque the bench motor cannot
    run, or a cycle longer than :data:`MAX_CYCLE_HOURS`.
    """
    table = source if isinstance(source, pd.DataFrame) else read_table(source)
    table = table.rename(columns=lambda c: str(c).strip())
    params = bench.BenchParams() if params is None else params
    if "duration_s" in table.columns:
        return _segment_cycle(table, params)
    if any(c in table.columns for c in RECORDED_COLS):
        return _recorded_cycle(table)
    raise CycleError(f"The cycle has neither the segment columns ({', '.join(SEGMENT_COLS)}) nor the Kaggle "
                     f"columns ({', '.join(RECORDED_COLS)}).")


def read_table(source) -> pd.DataFrame:
    """The rows of a cycle CSV (path or file-like), unchecked; :class:`CycleError` when unreadable."""
    name = f"'{os.fspath(source)}'" if isinstance(source, (str, os.PathLike)) else "the uploaded cycle"
    if isinstance(source, (str, os.PathLike)) and not Path(source).is_file():
        raise CycleError(f"The cycle file {name} does not exist.")
    try:
        return pd.read_csv(source)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError, ValueError) as exc:
        detail = (str(exc).strip().splitlines() or [type(exc).__name__])[0].rstrip(".")
        raise CycleError(f"The cycle file {name} could not be read as CSV ({detail}).") from exc


def _numbers(table: pd.DataFrame, columns, what: str, row_name: str) -> dict[str, np.ndarray]:
    """The columns as float64, or a :class:`CycleError` naming the first missing column or bad value."""
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise CycleError(f"The {what} lacks the column(s) {', '.join(repr(c) for c in missing)} "
                         f"(it needs {', '.join(columns)}).")
    if len(table) == 0:
        raise CycleError(f"The {what} has no rows.")
    out = {}
    for c in columns:
        values = pd.to_numeric(table[c], errors="coerce").to_numpy(np.float64, na_value=np.nan)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            v = table[c].iloc[bad[0]]
            shown = "empty" if pd.isna(v) else repr(v) if isinstance(v, str) else str(v)
            raise CycleError(f"Column '{c}' of the {what} has {bad.size} missing (NaN), non-numeric or infinite "
                             f"value(s), the first in {row_name} {bad[0] + 1} ({shown}).")
        out[c] = values
    return out


def _segment_cycle(table: pd.DataFrame, params: bench.BenchParams) -> Cycle:
    cols = _numbers(table, SEGMENT_COLS, "segment cycle", "segment")
    dt = bench.SAMPLE_PERIOD_S
    for i, d in enumerate(cols["duration_s"]):
        if d <= 0:
            raise CycleError(f"Segment {i + 1} has a duration of {d:g} s; every duration must be positive.")
    total_h = cols["duration_s"].sum() / 3600.0
    if total_h > MAX_CYCLE_HOURS:
        raise CycleError(f"The cycle lasts {total_h:.1f} h, longer than the {MAX_CYCLE_HOURS:g} h a what-if runs.")
    n_max = 1.2 * params.n_max
    table_env = bench.envelope_table(params)
    for i, (n, t) in enumerate(zip(cols["motor_speed"], cols["torque"])):
        if abs(n) > n_max:
            raise CycleError(f"Segment {i + 1} asks for {n:g} rpm; the bench motor runs at most {n_max:g} rpm.")
        top = float(bench.torque_envelope(n, params, table_env))
        limit = top if t >= 0 else min(top, -params.t_min)
        if abs(t) > limit:
            raise CycleError(f"Segment {i + 1} asks for {t:g} Nm at {n:g} rpm; the bench motor gives at most "
                             f"{limit:.0f} Nm there.")
    ends = np.round(np.cumsum(cols["duration_s"]) / dt).astype(np.int64)
    counts = np.diff(np.concatenate([[0], ends]))
    segment = np.repeat(np.arange(len(counts)), counts)          # (N,) the segment of each 2 Hz row
    speed, torque = cols["motor_speed"][segment], cols["torque"][segment]
    i_d, i_q = bench.operating_point(torque, speed, params)
    u_d, u_q = bench.dq_voltages(i_d, i_q, speed, 20.0, params)   # at 20 °C until the winding is known
    inputs = pd.DataFrame({"u_q": u_q, "u_d": u_d, "i_d": i_d, "i_q": i_q, "motor_speed": speed,
                           "torque": bench.torque_from_currents(i_d, i_q, params),
                           "coolant": cols["coolant"][segment], "ambient": cols["ambient"][segment]},
                          columns=list(RECORDED_COLS))
    return Cycle(kind="segments", inputs=inputs, measured=None, segments=table[list(SEGMENT_COLS)].copy())


def _recorded_cycle(table: pd.DataFrame) -> Cycle:
    cols = _numbers(table, RECORDED_COLS, "recorded cycle", "row")
    if "profile_id" in table.columns and table["profile_id"].nunique() > 1:
        raise CycleError(f"The recorded cycle holds {table['profile_id'].nunique()} profiles; a cycle is one "
                         "profile (keep the rows of one profile_id).")
    if len(table) * bench.SAMPLE_PERIOD_S / 3600.0 > MAX_CYCLE_HOURS:
        raise CycleError(f"The cycle has {len(table)} rows of 0.5 s, longer than the {MAX_CYCLE_HOURS:g} h a "
                         "what-if runs.")
    measured = None
    if all(t in table.columns for t in TARGET_COLS):
        measured = np.stack(list(_numbers(table, TARGET_COLS, "recorded cycle", "row").values()), axis=1)
    return Cycle(kind="recorded", inputs=pd.DataFrame(cols, columns=list(RECORDED_COLS)), measured=measured,
                 segments=None)


def default_start(cycle: Cycle) -> np.ndarray:
    """Start temperatures (°C, ``(4,)``, ``TARGET_COLS`` order): a recorded cycle's first measured
    temperatures, else a cold start at the cycle's first coolant temperature."""
    if cycle.measured is not None:
        return cycle.measured[0].copy()
    return np.full(len(TARGET_COLS), float(cycle.inputs["coolant"].iloc[0]))


def check_start(start_c) -> np.ndarray:
    """Start temperatures as float64 ``(4,)``, or a :class:`CycleError`."""
    start = np.asarray(start_c, np.float64).reshape(-1)
    if start.shape != (len(TARGET_COLS),) or not np.isfinite(start).all():
        raise CycleError(f"The start temperatures must be four finite numbers ({', '.join(TARGET_COLS)}), "
                         f"got {list(np.asarray(start_c).reshape(-1))}.")
    return start


# --------------------------------------------------------------------------- the bench's truth

def bench_truth(cycle: Cycle, start_c, params: bench.BenchParams | None = None) -> np.ndarray:
    """The bench's node temperatures over the cycle, °C, ``(N, 4)`` in ``TARGET_COLS`` order: the
    thermal network (E9)-(E12) from ``start_c`` at row 0, driven by the cycle's ``i_d, i_q``, speed,
    coolant and ambient (each held over its 0.5 s row, as :func:`pmsm_bench.simulate_thermal`)."""
    params = bench.BenchParams() if params is None else params
    x = cycle.inputs
    nodes = bench.simulate_thermal(_to_nodes(check_start(start_c)), x["i_d"].to_numpy(), x["i_q"].to_numpy(),
                                   x["motor_speed"].to_numpy(), x["coolant"].to_numpy(),
                                   x["ambient"].to_numpy(), params)
    return nodes[:, [bench.NODES.index(t) for t in TARGET_COLS]]


def _to_nodes(temps_c: np.ndarray) -> np.ndarray:
    """``TARGET_COLS`` order -> ``pmsm_bench.NODES`` order."""
    return np.asarray([temps_c[TARGET_COLS.index(n)] for n in bench.NODES], np.float64)


def kaggle_frame(cycle: Cycle, temps_c: np.ndarray, params: bench.BenchParams | None = None) -> pd.DataFrame:
    """The cycle as a Kaggle-format frame (``profile_id`` 0) with temperatures ``temps_c (N, 4)``.

    A segment cycle's voltages are recomputed with the winding resistance at ``temps_c``'s winding
    temperature (E2), as the bench records them; a recorded cycle keeps its own."""
    frame = cycle.inputs.copy()
    if cycle.kind == "segments":
        params = bench.BenchParams() if params is None else params
        frame["u_d"], frame["u_q"] = bench.dq_voltages(frame["i_d"].to_numpy(), frame["i_q"].to_numpy(),
                                                       frame["motor_speed"].to_numpy(),
                                                       temps_c[:, TARGET_COLS.index("stator_winding")], params)
    for k, t in enumerate(TARGET_COLS):
        frame[t] = temps_c[:, k]
    frame["profile_id"] = 0
    return frame


# --------------------------------------------------------------------------- estimating over a cycle

def rollout(estimate_window, y_known: np.ndarray, prediction_length: int, estimation_length: int) -> np.ndarray:
    """Estimates over a whole cycle from windows laid out as the Predictions page's
    (:func:`diagnostics.profile_window_starts`), taken in order.

    ``estimate_window(s, y_past)`` estimates steps ``s + P .. s + P + L - 1`` from ``y_past (P, 4)``
    and returns ``(L, 4)``. ``y_known (T, 4)`` holds the temperatures known beforehand (NaN where
    none); each window's past is ``y_known`` where known, else the estimates of earlier windows.
    Later windows only fill steps still empty. Returns ``(T, 4)``, NaN over the first ``P`` steps.
    """
    P, L = prediction_length, estimation_length
    starts, _ = profile_window_starts(len(y_known), P, L)
    y_hat = np.full(y_known.shape, np.nan)
    for s in starts:
        past = np.where(np.isfinite(y_known[s:s + P]), y_known[s:s + P], y_hat[s:s + P])
        if not np.isfinite(past).all():
            raise ValueError(f"the window at step {s} has no past: steps before it are neither known nor estimated")
        rows = slice(s + P, s + P + L)
        empty = np.isnan(y_hat[rows, 0])
        y_hat[rows][empty] = np.asarray(estimate_window(int(s), past), np.float64)[empty]
    return y_hat


def model_window(params, config: Config, u: np.ndarray):
    """:func:`rollout`'s window estimator for a complexNDM on normalised inputs ``u (T, n_inputs)``."""
    P, L = config.prediction_length, config.estimation_length
    u = jnp.asarray(u, jnp.float32)

    def estimate(s, past):
        y_past = jnp.asarray(past.reshape(1, P * past.shape[1]), jnp.float32)
        return np.asarray(_estimate(params, y_past, jax.lax.dynamic_slice_in_dim(u, s + P, L)[None], config))[0]
    return estimate


@partial(jax.jit, static_argnames="config")
def _estimate(params, y_past, u, config: Config):
    """``apply_model``'s estimates alone, compiled once per config and shape."""
    return apply_model(params, y_past, u, config)[0]


def linear_window(model: LinearModel, u: np.ndarray, prediction_length: int, estimation_length: int):
    """:func:`rollout`'s window estimator for the linear baseline (its EWMAs run over the whole cycle)."""
    e_all = ewma(np.asarray(u, np.float64), model.spans)
    y0 = np.zeros((len(u), model.coef.shape[1]))

    def estimate(s, past):
        y0[s + prediction_length - 1] = past[-1]
        x = linear_features(e_all, y0, np.array([s]), prediction_length, estimation_length, model.decays,
                            model.window_terms)
        return (x @ model.coef)[0]
    return estimate


def persistence_window(estimation_length: int):
    """:func:`rollout`'s window estimator for persistence: the last past temperature, held."""
    return lambda s, past: np.broadcast_to(past[-1], (estimation_length, past.shape[1]))


@dataclass(frozen=True)
class WhatIf:
    """A what-if over one cycle, one row per model step of ``dt_s`` seconds, °C."""
    time_s: np.ndarray              # (T,) start of each model step, s from the cycle's start
    dt_s: float                     # model step, s
    estimates: dict                 # ESTIMATORS name -> (T, 4) °C (NaN over the first P steps with anchor)
    truth: np.ndarray | None        # (T, 4) °C the bench's temperatures, or None off the bench
    measured: np.ndarray | None     # (T, 4) °C a recorded cycle's measurements, or None
    inputs: dict                    # column -> (T,) the cycle's inputs at each step, physical units
    start_c: np.ndarray             # (4,) °C start temperatures
    anchor: bool                    # windows started from the measured temperatures
    warnings: tuple                 # RangeWarning, one per input that leaves the training range

    def errors(self) -> dict | None:
        """Table III metrics (K) of each estimator against the bench's truth over the estimated steps."""
        if self.truth is None:
            return None
        keep = np.isfinite(self.estimates[ESTIMATORS[0]]).all(axis=1)
        return {name: error_metrics(y[keep], self.truth[keep], TARGET_COLS) for name, y in self.estimates.items()}


def whatif(params, config: Config, linear: LinearModel, scales: dict, cycle: Cycle, start_c, *,
           anchor: bool = False, truth: bool = False, ranges: dict | None = None,
           params_bench: bench.BenchParams | None = None) -> WhatIf:
    """Every estimator over ``cycle`` from ``start_c`` (°C, ``(4,)``), see the module docstring.

    ``truth``: also run the bench (:func:`bench_truth`; a segment cycle's voltages always use it).
    ``anchor``: start every window from a recorded cycle's measured temperatures. ``ranges``: the
    training profiles' ranges (:func:`training_ranges`) to warn against.
    """
    start = check_start(start_c)
    if anchor and cycle.measured is None:
        raise CycleError("Starting the windows from measured temperatures needs a recorded cycle with the four "
                         f"temperature columns ({', '.join(TARGET_COLS)}).")
    P, L, k = config.prediction_length, config.estimation_length, config.downsample
    need_truth = truth or cycle.kind == "segments"
    true_c = bench_truth(cycle, start, params_bench) if need_truth else None
    temps = cycle.measured if cycle.measured is not None else true_c if true_c is not None \
        else np.repeat(start[None], len(cycle.inputs), axis=0)
    frame = kaggle_frame(cycle, temps, params_bench)
    u, y = profile_arrays(frame, 0, scales, k)                       # (T, 10), (T, 4) normalised
    T = len(u)
    if anchor:
        u_ext, y_known, head = u, np.asarray(y, np.float64), 0
    else:                                                            # the held start before the cycle
        start_n = start / np.asarray([scales[t] for t in TARGET_COLS])
        u_ext = np.concatenate([np.repeat(u[:1], P, axis=0), u])
        y_known = np.concatenate([np.repeat(start_n[None], P, axis=0), np.full((T, len(TARGET_COLS)), np.nan)])
        head = P
    pad = max(0, P + L - len(u_ext))                                 # a cycle shorter than one window
    u_ext = np.concatenate([u_ext, np.repeat(u_ext[-1:], pad, axis=0)])
    y_known = np.concatenate([y_known, np.full((pad, len(TARGET_COLS)), np.nan)])
    windows = {"complexNDM": model_window(params, config, u_ext),
               "linear": linear_window(linear, u_ext, P, L), "persistence": persistence_window(L)}
    estimates = {name: np.asarray(to_celsius(rollout(w, y_known, P, L)[head:head + T], scales))
                 for name, w in windows.items()}
    ds = _downsample(frame, k)
    return WhatIf(time_s=np.arange(T) * config.dt_s, dt_s=config.dt_s, estimates=estimates,
                  truth=None if not truth else _block_mean(true_c, k),
                  measured=None if cycle.measured is None else _block_mean(cycle.measured, k),
                  inputs={c: ds[c] for c in INPUT_COLS}, start_c=start, anchor=anchor,
                  warnings=tuple(range_warnings(frame, ranges, start)) if ranges else ())


def _block_mean(x: np.ndarray, k: int) -> np.ndarray:
    return downsample_mean(np.asarray(x, np.float64), k)


def _downsample(frame: pd.DataFrame, k: int) -> dict[str, np.ndarray]:
    full = add_derived(frame)
    return {c: _block_mean(full[c].to_numpy(np.float64), k) for c in INPUT_COLS}


# --------------------------------------------------------------------------- ranges and limits

def training_ranges(frame: pd.DataFrame, config: Config) -> dict[str, tuple[float, float]]:
    """``column -> (lowest, highest)`` over the raw rows of the training profiles (every profile that
    is neither a validation nor a test profile), for the inputs (derived ones included) and targets."""
    held = set(config.val_profiles) | set(config.test_profiles)
    rows = add_derived(frame.loc[~frame["profile_id"].isin(held)])
    return {c: (float(rows[c].min()), float(rows[c].max())) for c in INPUT_COLS + TARGET_COLS}


@dataclass(frozen=True)
class RangeWarning:
    column: str                     # the input (or the start temperature of a target)
    side: str                       # "above" or "below"
    extreme: float                  # the cycle's most extreme value, physical units
    bound: float                    # the training profiles' highest (or lowest) value
    first_s: float                  # first time outside, s
    outside_s: float                # total time outside, s

    @property
    def excess(self) -> float:
        return abs(self.extreme - self.bound)

    def sentence(self) -> str:
        unit = UNITS.get(self.column, "")
        word = "highest" if self.side == "above" else "lowest"
        what = f"The start temperature of {self.column}" if self.column in TARGET_COLS else self.column
        span = "" if self.column in TARGET_COLS else \
            f", for {_clock(self.outside_s)} in all from {_clock(self.first_s)}"
        return (f"{what} reaches {self.extreme:,.1f} {unit}, {self.excess:,.1f} {unit} {self.side} the training "
                f"profiles' {word} ({self.bound:,.1f} {unit}){span}: the model extrapolates there.")


def range_warnings(frame: pd.DataFrame, ranges: dict, start_c=None,
                   tolerance: float = RANGE_TOLERANCE) -> list[RangeWarning]:
    """Each input column of a Kaggle-format cycle ``frame`` (2 Hz rows; derived columns are added)
    that leaves ``ranges`` (:func:`training_ranges`) by more than ``tolerance`` of the range's width,
    on either side; and each start temperature that does."""
    full = add_derived(frame)
    t = np.arange(len(full)) * bench.SAMPLE_PERIOD_S
    out = []
    for c in INPUT_COLS:
        lo, hi = ranges[c]
        slack = tolerance * max(hi - lo, 1e-9)
        x = full[c].to_numpy(np.float64)
        for side, outside, extreme, bound in (("above", x > hi + slack, x.max(), hi),
                                              ("below", x < lo - slack, x.min(), lo)):
            if outside.any():
                out.append(RangeWarning(c, side, float(extreme), bound, float(t[np.argmax(outside)]),
                                        float(outside.sum() * bench.SAMPLE_PERIOD_S)))
    if start_c is not None:
        for c, v in zip(TARGET_COLS, np.asarray(start_c, np.float64)):
            lo, hi = ranges[c]
            slack = tolerance * max(hi - lo, 1e-9)
            if v > hi + slack or v < lo - slack:
                out.append(RangeWarning(c, "above" if v > hi else "below", float(v), hi if v > hi else lo, 0.0, 0.0))
    return out


def first_crossing(time_s: np.ndarray, values: np.ndarray, limit: float) -> float | None:
    """When ``values (T,)`` first reaches ``limit``, s: linearly interpolated between the step below
    the limit and the step at or above it; ``time_s[0]`` when the first finite value is already at or
    above it; ``None`` when it never is. NaN steps are left out."""
    keep = np.isfinite(values)
    t, v = np.asarray(time_s, np.float64)[keep], np.asarray(values, np.float64)[keep]
    above = np.flatnonzero(v >= limit)
    if above.size == 0:
        return None
    i = int(above[0])
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (limit - v[i - 1]) / (v[i] - v[i - 1]) * (t[i] - t[i - 1]))


def limit_readout(result: WhatIf, limits: dict) -> list[str]:
    """One sentence per target with a limit (``target -> °C``): when each estimator (and the bench)
    first reaches it, and the peak of each."""
    series = dict(result.estimates)
    if result.truth is not None:
        series["bench"] = result.truth
    if result.measured is not None:
        series["measured"] = result.measured
    lines = []
    for target, limit in limits.items():
        if limit is None:
            continue
        k = TARGET_COLS.index(target)
        parts, peaks = [], []
        for name, y in series.items():
            when = first_crossing(result.time_s, y[:, k], float(limit))
            parts.append(f"{name} {'never' if when is None else 'at ' + _clock(when)}")
            peaks.append(f"{name} {np.nanmax(y[:, k]):.1f} °C")
        lines.append(f"{target} reaches {float(limit):g} °C: {', '.join(parts)} (peak: {', '.join(peaks)}).")
    return lines


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


# --------------------------------------------------------------------------- a run's what-if, as a table

def run_whatif(run, cycle: Cycle, start_c=None, *, which: str = "best", anchor: bool = False,
               frame=None) -> WhatIf:
    """:func:`whatif` of a run folder's ``which`` parameters, with its linear baseline, its scales and
    its training ranges; the bench's truth when the run was trained on the bench."""
    run = Run(run)
    loaded = load_run(run, which, frame)
    linear = run_linear(run, loaded.config, {**loaded.info, "scales": loaded.scales}, frame=loaded.frame)
    start = default_start(cycle) if start_c is None else start_c
    return whatif(loaded.params, loaded.config, linear, loaded.scales, cycle, start, anchor=anchor,
                  truth=loaded.info.get("source") == "synthetic",
                  ranges=training_ranges(loaded.frame, loaded.config))


def estimates_table(result: WhatIf) -> pd.DataFrame:
    """The what-if as one table: ``time_s``, the cycle's speed, torque, coolant and ambient, then
    ``<target>_<estimator>`` for every estimator (and ``_bench``, ``_measured`` when known), °C."""
    cols = {"time_s": result.time_s, **{c: result.inputs[c] for c in ("motor_speed", "torque", "coolant", "ambient")}}
    series = {**{name.lower(): y for name, y in result.estimates.items()},
              **({"bench": result.truth} if result.truth is not None else {}),
              **({"measured": result.measured} if result.measured is not None else {})}
    for k, t in enumerate(TARGET_COLS):
        for name, y in series.items():
            cols[f"{t}_{name}"] = y[:, k]
    return pd.DataFrame(cols)


def write_estimates(path, result: WhatIf) -> None:
    """:func:`estimates_table` as a CSV file, written atomically."""
    buf = io.StringIO()
    estimates_table(result).to_csv(buf, index=False, float_format="%.4f")
    atomic_write_bytes(Path(path), buf.getvalue().encode())


def error_rows(result: WhatIf) -> list[dict] | None:
    """RMSE (K) of each estimator against the bench per target, one row per target and one for all four."""
    errors = result.errors()
    if errors is None:
        return None
    rows = [{"target": t, **{f"{n} RMSE (K)": e["per_target"][t]["rmse_K"] for n, e in errors.items()}}
            for t in TARGET_COLS]
    rows.append({"target": "all four", **{f"{n} RMSE (K)": e["test_rmse_K"] for n, e in errors.items()}})
    return rows

