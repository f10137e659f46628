"""Drive-cycle what-if: a trained model's four temperatures over a cycle the user makes up
(:mod:`cycles` reads and checks the cycle).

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
training profiles, :attr:`WhatIf.outside` flags every model step where one does, and
:func:`first_crossing` gives when a temperature reaches a limit. Several runs over one cycle, with the
band they span, are :mod:`ensemble`'s.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from complexndm_core.data import bench
from complexndm_core.data.baselines import LinearModel, ewma, linear_features
from complexndm_core.data.frames import INPUT_COLS, TARGET_COLS, add_derived, downsample_mean, profile_arrays, to_celsius
from complexndm_core.model.config import Config
from complexndm_core.model.metrics import error_metrics
from complexndm_core.model.network import apply_model
from complexndm_core.readouts.cycles import Cycle, CycleError, check_start, default_start
from complexndm_core.readouts.diagnostics import profile_window_starts
from complexndm_core.readouts.experiment import load_run, run_linear
from complexndm_core.runs.folder import Run
from complexndm_core.training.loop import PER_MODEL_FIELDS

RANGE_TOLERANCE = 0.01           # share of a training range a cycle may exceed it by without a warning
ESTIMATORS = ("complexNDM", "linear", "persistence")
UNITS = {"ambient": "°C", "coolant": "°C", "u_d": "V", "u_q": "V", "motor_speed": "rpm", "torque": "Nm",
         "i_d": "A", "i_q": "A", "i_s": "A", "u_s": "V", **{t: "°C" for t in TARGET_COLS}}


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

    program = program_config(config)

    def estimate(s, past):
        y_past = jnp.asarray(past.reshape(1, P * past.shape[1]), jnp.float32)
        return np.asarray(_estimate(params, y_past, jax.lax.dynamic_slice_in_dim(u, s + P, L)[None], program))[0]
    return estimate


def program_config(config: Config) -> Config:
    """``config`` with the fields models trained together may differ in (``PER_MODEL_FIELDS``: the
    seed, the ring, Q) and its edits at their defaults: the same program, so that the seeds of a plan
    or the cells of a grid share one compile."""
    default = Config()
    return config.replace(edits=(), **{k: getattr(default, k) for k in PER_MODEL_FIELDS})


@partial(jax.jit, static_argnames="config")
def _estimate(params, y_past, u, config: Config):
    """``apply_model``'s estimates alone, compiled once per :func:`program_config` and shape."""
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
    outside: dict = None            # input -> (T,) bool: steps where it leaves the training range (only those that do)

    @property
    def extrapolated(self) -> np.ndarray:
        """``(T,)`` bool: the steps where an input leaves the training range, so the model extrapolates."""
        flags = np.zeros(len(self.time_s), bool)
        for mask in (self.outside or {}).values():
            flags |= mask
        return flags

    def outside_at(self, step: int) -> tuple[str, ...]:
        """The inputs outside the training range at model step ``step``."""
        return tuple(c for c, mask in (self.outside or {}).items() if mask[step])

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
    if anchor and len(cycle.measured_targets) < len(TARGET_COLS):
        lacks = [t for t in TARGET_COLS if t not in cycle.measured_targets]
        raise CycleError("Starting the windows from measured temperatures needs a recorded cycle with the four "
                         f"temperature columns; this one lacks {', '.join(lacks)}.")
    P, L, k = config.prediction_length, config.estimation_length, config.downsample
    need_truth = truth or cycle.kind == "segments"
    true_c = bench_truth(cycle, start, params_bench) if need_truth else None
    known = true_c if true_c is not None else np.repeat(start[None], len(cycle.inputs), axis=0)
    temps = known if cycle.measured is None else np.where(np.isfinite(cycle.measured), cycle.measured, known)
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
    outside = {c: _block_mean(m.astype(np.float64), k) > 0 for c, m in outside_masks(frame, ranges).items()} \
        if ranges else {}
    return WhatIf(time_s=np.arange(T) * config.dt_s, dt_s=config.dt_s, estimates=estimates,
                  truth=None if not truth else _block_mean(true_c, k),
                  measured=None if cycle.measured is None else _block_mean(cycle.measured, k),
                  inputs={c: ds[c] for c in INPUT_COLS}, start_c=start, anchor=anchor,
                  warnings=tuple(range_warnings(frame, ranges, start)) if ranges else (), outside=outside)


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
            f", for {clock(self.outside_s)} in all from {clock(self.first_s)}"
        return (f"{what} reaches {self.extreme:,.1f} {unit}, {self.excess:,.1f} {unit} {self.side} the training "
                f"profiles' {word} ({self.bound:,.1f} {unit}){span}: the model extrapolates there.")


def outside_masks(frame: pd.DataFrame, ranges: dict, tolerance: float = RANGE_TOLERANCE) -> dict[str, np.ndarray]:
    """``input -> (N,) bool``: the rows of a Kaggle-format cycle ``frame`` (derived columns added) where
    the input leaves ``ranges`` (:func:`training_ranges`) by more than ``tolerance`` of the range's
    width, on either side; only the inputs that do."""
    full = add_derived(frame)
    out = {}
    for c in INPUT_COLS:
        lo, hi = ranges[c]
        slack = tolerance * max(hi - lo, 1e-9)
        x = full[c].to_numpy(np.float64)
        mask = (x > hi + slack) | (x < lo - slack)
        if mask.any():
            out[c] = mask
    return out


def range_warnings(frame: pd.DataFrame, ranges: dict, start_c=None,
                   tolerance: float = RANGE_TOLERANCE) -> list[RangeWarning]:
    """Each input column of a Kaggle-format cycle ``frame`` (2 Hz rows; derived columns are added)
    that leaves ``ranges`` (:func:`training_ranges`) by more than ``tolerance`` of the range's width
    (:func:`outside_masks`), on either side; and each start temperature that does."""
    full = add_derived(frame)
    t = np.arange(len(full)) * bench.SAMPLE_PERIOD_S
    out = []
    for c, mask in outside_masks(frame, ranges, tolerance).items():
        lo, hi = ranges[c]
        x = full[c].to_numpy(np.float64)
        for side, outside, extreme, bound in (("above", mask & (x > hi), x.max(), hi),
                                              ("below", mask & (x < lo), x.min(), lo)):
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


def clock(seconds: float) -> str:
    """``2470 -> '0:41:10'``: a time into the cycle, h:mm:ss."""
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


# --------------------------------------------------------------------------- a run's what-if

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
