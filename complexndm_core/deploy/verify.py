"""What an export is checked against and what one update costs.

* :func:`verify`: the exported files and the JAX observer replay the run's test profiles sample by sample
  (``deploy.replay``, the Predictions page's start rule); their largest difference, K, with the profile
  and model step where it is, must be at most :data:`TOLERANCE_K`. The JAX observer's largest difference
  from the windowed model (``diagnostics.estimate_profile``, what the Predictions page shows) is
  reported beside it.
* :func:`latencies`: the wall time of one ``update`` call (numpy in, numpy out, as a Python caller
  pays it) in each runtime, the calls alternating between the runtimes; median and 99th percentile.
* :func:`update_cost`: XLA's count of the update's floating-point operations.
"""
from __future__ import annotations

import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from complexndm_core.deploy.observer import Observer, ObserverModel, observer_programs, program_shapes
from complexndm_core.deploy.replay import Recording, replay

TOLERANCE_K = 1e-3           # the largest difference an export may have from the JAX observer
LATENCY_CALLS = 2000         # timed update calls per runtime
WARMUP_CALLS = 200           # untimed calls first


class VerificationError(RuntimeError):
    """Exported files whose estimates differ from the JAX observer's by more than :data:`TOLERANCE_K`."""


def largest_difference(a: np.ndarray, b: np.ndarray) -> tuple[float, int]:
    """``(max |a - b|, its step)`` over two ``(T, 4)`` estimates; where one is NaN and the other is not,
    the difference is infinite (the first such step)."""
    apart = np.isnan(a) != np.isnan(b)
    if apart.any():
        return float("inf"), int(np.flatnonzero(apart.any(axis=1))[0])
    diff = np.where(np.isnan(a), 0.0, np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64)))
    step = int(np.argmax(diff.max(axis=1)))
    return float(diff[step].max()), step


def verify(exported: Observer, reference: Observer, recordings: list[Recording],
           windowed: Callable[[int], np.ndarray] | None = None, progress: Callable[[str], None] | None = None) -> dict:
    """Replay every recording through both observers; the verification record of ``model.json``.

    ``windowed(profile_id)``, when given, is the windowed model's estimate of that profile, ``(T, 4)`` °C.
    """
    say = progress or (lambda text: None)
    rows, t0 = [], time.perf_counter()
    for rec in recordings:
        say(f"verifying on profile {rec.profile_id}")
        a, b = replay(exported, rec).estimates, replay(reference, rec).estimates
        diff, step = largest_difference(a, b)
        row = {"profile": rec.profile_id, "steps": len(a), "max_diff_K": diff, "step": step}
        if windowed is not None:
            row["windowed_max_diff_K"], row["windowed_step"] = largest_difference(b, windowed(rec.profile_id))
        rows.append(row)
    worst = max(rows, key=lambda r: r["max_diff_K"])
    out = {"tolerance_K": TOLERANCE_K, "anchor": "measured", "passed": worst["max_diff_K"] <= TOLERANCE_K,
           "max_diff_K": worst["max_diff_K"], "profile": worst["profile"], "step": worst["step"],
           "profiles": rows, "seconds": time.perf_counter() - t0}
    if windowed is not None:
        out["windowed_max_diff_K"] = max(r["windowed_max_diff_K"] for r in rows)
    return out


def failure_sentence(check: dict, name: str) -> str:
    """One sentence for a failed :func:`verify`."""
    return (f"The exported {name} differs from the JAX observer by {check['max_diff_K']:.3g} K on profile "
            f"{check['profile']} at model step {check['step']}, more than {check['tolerance_K']:g} K.")


def latencies(observers: dict[str, Observer], calls: int = LATENCY_CALLS) -> dict:
    """``{name: {"median_us", "p99_us", "calls"}}`` of one ``update`` in each observer's runtime, from a
    start at 40 °C with 25 °C inputs and the rest 0; the calls alternate between the runtimes."""
    prepared = {}
    for name, obs in observers.items():
        spec = obs.spec
        x = np.asarray(obs.start_program(np.full((spec.prediction_length, 4), 40.0, np.float32)), np.float32)
        f = np.zeros(10, np.float32)
        f[:2] = 25.0
        prepared[name] = (obs.update_program, x, f)
    times = {name: np.empty(calls) for name in observers}
    for i in range(-WARMUP_CALLS, calls):
        for name, (update, x, f) in prepared.items():
            t = time.perf_counter()
            update(x, f)
            if i >= 0:
                times[name][i] = time.perf_counter() - t
    return {name: {"median_us": float(np.median(t) * 1e6), "p99_us": float(np.percentile(t, 99) * 1e6),
                   "calls": calls} for name, t in times.items()}


def update_cost(model: ObserverModel) -> dict:
    """``{"flops_per_update", "transcendentals_per_update"}``: XLA's cost analysis of the compiled update
    (an add and a multiply count one each; the sigmoids of the Swish layers are the transcendentals)."""
    _, update = observer_programs(model)
    shapes = [jax.ShapeDtypeStruct(s, jnp.float32) for s in program_shapes(model.spec)[1]]
    cost = jax.jit(update).lower(*shapes).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return {"flops_per_update": int(cost.get("flops", 0)), "transcendentals_per_update": int(cost.get("transcendentals", 0))}


def constant_count(model: ObserverModel) -> int:
    """Real numbers inside the programs: the cut parameters, the eigenvalues, the start's gain, the scales."""
    arrays = jax.tree_util.tree_leaves(model.params) + [model.lam_re, model.lam_im, model.input_scales,
                                                        model.target_scales]
    return int(sum(np.size(a) for a in arrays) + (0 if model.gain is None else model.gain.size))
