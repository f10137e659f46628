"""The baseline of the step-time target: a straightforward port of the paper's model in plain JAX,
one step a call, against the trainer's step (``speed.trainer``), timed alternately."""
from __future__ import annotations

import statistics
import time

import jax
import jax.numpy as jnp

from complexndm_core.data.frames import gather_windows
from complexndm_core.model.config import Config
from complexndm_core.model.eigen import eigenvalues
from complexndm_core.model.losses import inference_loss, smoothness_loss, total_loss
from complexndm_core.model.network import complex_mlp, init_params, readout
from complexndm_core.model.recurrence import resolve_mode
from complexndm_core.speed.measure import bench_config, random_series, ratio_stats, time_alternately
from complexndm_core.speed.trainer import trainer_call
from complexndm_core.training.step import guarded_update, make_optimizer

DEFAULT_REPEATS = 10


def reference_losses(params: dict, y_past: jax.Array, u: jax.Array, y: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(l_inf, l_smth)`` as a straightforward port of the paper's model computes them: the
    baseline of the step-time target, on the same parameters.

    Complex arrays throughout, the model's literal MLPs and read-out (``model.complex_mlp``,
    ``model.readout``) on 3-D ``(B, L, F)`` arrays, lambda tiled to ``(B, L, N)`` and
    ``jax.lax.associative_scan`` over time, all states stored, autodiff for the gradient. Args as
    :func:`complexndm_core.model.network.fused_losses`; equal to it to float rounding.
    """
    B, L = u.shape[0], u.shape[1]
    x0 = complex_mlp(params["f0"], y_past)                                     # (B, N)
    bu = complex_mlp(params["fu"], u)                                          # (B, L, N)
    lam = eigenvalues(params["v_log"], params["theta_log"])
    lam_t = jnp.tile(lam, (B, L, 1))                                           # (B, L, N)
    bu = bu.at[:, 0].add(lam[None, :] * x0)
    _, xs = jax.lax.associative_scan(lambda a, b: (a[0] * b[0], b[0] * a[1] + b[1]), (lam_t, bu), axis=1)
    return inference_loss(readout(params, xs), y), smoothness_loss(jnp.concatenate([x0[:, None], xs], axis=1))


def reference_step(config: Config, optimizer):
    """Jitted ``step(params, opt_state, u_all, y_all, starts) -> (params, opt_state, metrics)`` of the
    straightforward port: eq. 9 (``losses.total_loss``) on :func:`reference_losses`, its gradient by
    autodiff, and the trainer's own update (``step.guarded_update``), on one device."""
    P, L, q = config.prediction_length, config.estimation_length, config.smooth_q

    def step(params, opt_state, u_all, y_all, starts):
        y_past, u, y = gather_windows(u_all, y_all, starts, P, L)
        loss, grads = jax.value_and_grad(lambda p: total_loss(*reference_losses(p, y_past, u, y), q))(params)
        params, opt_state, grad_norm, finite, _ = guarded_update(optimizer, params, opt_state, grads, loss)
        return params, opt_state, {"loss": loss, "grad_norm": grad_norm, "finite": finite}

    return jax.jit(step, donate_argnums=(0, 1))


def reference_call(config: Config, key: jax.Array):
    """One step of :func:`reference_step` a call on random windows, compiled: ``(call, compile_s)``."""
    k_init, k_data = jax.random.split(key)
    params = init_params(k_init, config)
    optimizer = make_optimizer(config, total_steps=1000)
    with jax.numpy_dtype_promotion("standard"):
        opt_state = optimizer.init(params)
    data = random_series(k_data, config, config.batch_size)
    t0 = time.perf_counter()
    compiled = reference_step(config, optimizer).lower(params, opt_state, *data).compile()
    compile_s = time.perf_counter() - t0
    state = {"p": params, "s": opt_state}

    def call():
        state["p"], state["s"], m = compiled(state["p"], state["s"], *data)
        return m

    return call, compile_s


def bench_reference(length: int = 128, *, batch_size: int = 1024, repeats: int = DEFAULT_REPEATS, key: jax.Array,
                    mode: str | None = None, base: Config | None = None) -> dict:
    """The trainer's step (``speed.trainer``, in ``mode``, default what ``auto`` picks) against
    :func:`reference_step`, timed alternately (``measure.time_alternately``), ms a step.

    Returns ``{"length", "batch_size", "mode", "devices", "reference_ms", "best_ms"`` (medians),
    ``"speedup"`` (the ratio of the medians), ``"speedup_paired"`` (the median of the per-round
    ratios), ``"reference_compile_s", "reference_ms_all", "best_ms_all", "steps_per_call"}``.
    """
    mode = mode or resolve_mode("auto", length, batch_size)
    config = bench_config(length, batch_size, base)
    best = trainer_call(config.replace(mode=mode), key=key)
    ref, ref_compile = reference_call(config, key)
    ms = time_alternately({"reference": ref, "best": best.call}, repeats, {"best": best.n})
    r = ratio_stats(ms["reference"], ms["best"])
    return {"length": length, "batch_size": batch_size, "mode": mode, "devices": best.info["devices"],
            "reference_ms": statistics.median(ms["reference"]), "best_ms": statistics.median(ms["best"]),
            "speedup": r["ratio"], "speedup_paired": r["ratio_paired"], "reference_compile_s": ref_compile,
            "reference_ms_all": ms["reference"], "best_ms_all": ms["best"], "steps_per_call": best.n}
