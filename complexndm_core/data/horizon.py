"""Error by step k inside the window: the model and both baselines, per target, on the same windows.

A window's first estimated step (k = 1) follows the measured start temperature ``y_0`` by one model
step, so persistence (``y_t = y_0``) is nearly exact there and its error grows with k; a model that
loses ``y_0`` on its way through ``f0``, lambda and ``C`` shows it as an error already at k = 1.
The curves say where in the window each estimator errs:

* :func:`errors_by_step`: ``{name: (L, n_targets)}`` RMSE (K) at every step, from estimates on one
  set of windows (the model's test estimates and ``baselines.baseline_estimates``);
* :func:`by_step_block`: the same at a few chosen steps (:data:`BLOCK_STEPS` and ``L``), the block
  of ``summary.json`` and ``complexndm evaluate``;
* :func:`curves_record` and :func:`write_curves`: the whole curves as JSON, the run folder's
  :data:`CURVES_FILE`;
* :func:`compare_on_windows`: a model's estimates beside both baselines, their metrics and curves
  (what ``train`` and ``experiment.evaluate_run`` report).
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from complexndm_core.common.files import write_json
from complexndm_core.data.baselines import baseline_estimates, metrics_of
from complexndm_core.data.frames import TARGET_COLS
from complexndm_core.model.metrics import TEMPERATURE_SCALE, rmse_by_step

BLOCK_STEPS = (1, 8, 32, 64)    # the steps k of the summary block (L is added, larger ones dropped)
CURVES_FILE = "by_step.json"    # the whole curves in a run folder


def errors_by_step(estimates: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, np.ndarray]:
    """RMSE (K) at each step k of the window, per target, of every estimator on the same windows.

    Args:
      estimates: ``{name: (y_hat, y)}``, e.g. ``{"model": ..., "persistence": ..., "linear": ...}``,
        each array ``(n_windows, L, n_targets)`` in normalised units (temperature / 100 °C), every
        ``y`` the same truth (``ValueError`` otherwise: the estimators must share their windows).
    Returns:
      ``{name: (L, n_targets)}`` float64 in kelvin; row ``k - 1`` is step k (k = 1 the first
      estimated step after the past), :func:`metrics.rmse_by_step` of the kelvin arrays.
    """
    if not estimates:
        raise ValueError("errors_by_step needs at least one estimator")
    truth = next(iter(estimates.values()))[1]
    out = {}
    for name, (y_hat, y) in estimates.items():
        if np.shape(y) != np.shape(truth) or not np.array_equal(y, truth):
            raise ValueError(f"the estimates of {name!r} are not on the same windows as the others")
        out[name] = rmse_by_step(np.asarray(y_hat, np.float64) * TEMPERATURE_SCALE,
                                 np.asarray(y, np.float64) * TEMPERATURE_SCALE)
    return out


def block_steps(length: int, steps=BLOCK_STEPS) -> list[int]:
    """The chosen steps that exist in a window of ``length`` steps, and ``length`` itself, sorted."""
    return sorted({int(k) for k in steps if 1 <= k <= length} | {int(length)})


def by_step_block(curves: Mapping[str, np.ndarray], steps=BLOCK_STEPS, target_names=TARGET_COLS) -> dict:
    """The curves of :func:`errors_by_step` at a few steps: ``{"k": [1, 8, 32, 64, L], "rmse_K":
    {name: {target: [RMSE at each k]}}}`` (JSON-ready; k past the window's length is left out)."""
    length = next(iter(curves.values())).shape[0]
    ks = block_steps(length, steps)
    rows = [k - 1 for k in ks]
    return {"k": ks, "rmse_K": {name: {t: [float(c[r, i]) for r in rows] for i, t in enumerate(target_names)}
                                for name, c in curves.items()}}


def curves_record(curves: Mapping[str, np.ndarray], target_names=TARGET_COLS) -> dict:
    """The whole curves, JSON-ready: ``{"k": [1..L], "rmse_K": {name: {target: [L values]}}}``."""
    return by_step_block(curves, steps=range(1, next(iter(curves.values())).shape[0] + 1),
                         target_names=target_names)


def write_curves(path, curves: Mapping[str, np.ndarray], target_names=TARGET_COLS) -> None:
    """Write :func:`curves_record` to ``path`` atomically (``files.write_json``)."""
    write_json(path, curves_record(curves, target_names))


def compare_on_windows(y_hat: np.ndarray, y: np.ndarray, linear, split, prediction_length: int,
                       estimation_length: int) -> dict:
    """The model's estimates beside both baselines on ``split``'s windows, as an evaluation reports them.

    Args: ``y_hat``, ``y`` ``(n_windows, L, n_targets)`` normalised, the model's estimates over every
    window of ``split`` in order (``step.predict_split``); ``linear`` a ``baselines.LinearModel``.
    Returns ``{"baselines": {name: Table III metrics}, "by_step": by_step_block, "curves": {name:
    (L, n_targets)}}`` with names ``model``, ``persistence`` and ``linear`` in the curves.
    """
    est = baseline_estimates(linear, split, prediction_length, estimation_length)
    curves = errors_by_step({"model": (y_hat, y), **est})
    return {"baselines": {name: metrics_of(*pair) for name, pair in est.items()},
            "by_step": by_step_block(curves), "curves": curves}
