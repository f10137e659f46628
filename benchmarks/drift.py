"""Why a target's error grows with the step k inside the window: a trained run taken apart.

    PYTHONPATH=. python benchmarks/drift.py RUN_DIR [RUN_DIR ...] [--json]

For each run (``benchmarks/motors.py --keep-runs`` writes them), on its test windows:

* the slowest modes: their time constants ``-dt / ln|lambda|`` (steps) beside the motor's yoke
  time constant (``motors.yoke_time_constant``), and each one's share in every target
  (``diagnostics.mode_shares``);
* what fu feeds them: the share of each input in the slow modes' input terms (the RMS of fu's
  Jacobian times the input's spread over the test samples);
* the start: the estimate is linear in ``x_0`` (``y_t = y_0 + Re(C (lambda^t - 1) x_0) + Re(C z_t)``
  with the offset start, ``z_t`` the input-driven part), so the best ``x_0`` of each window is a
  least-squares fit. The RMSE by step of the model, of the model with that best start (what the
  trained dynamics allow), and of the model whose start is a linear map of ``y_past`` fitted to the
  best starts on training windows (what a linear path in f0 could give), each with the slope of its
  RMSE against k, beside the linear baseline's.
"""
from __future__ import annotations

import argparse
import json
import sys

import jax.numpy as jnp
import numpy as np

from complexndm_core.data.baselines import baseline_estimates
from complexndm_core.data.frames import INPUT_COLS, TARGET_COLS, gather_windows
from complexndm_core.data.motors import draw_motor, yoke_time_constant
from complexndm_core.model.metrics import TEMPERATURE_SCALE, rmse_by_step
from complexndm_core.model.network import complex_mlp
from complexndm_core.readouts.anatomy import growth_slopes
from complexndm_core.readouts.diagnostics import eigenvalues_np, mode_shares
from complexndm_core.readouts.experiment import load_run, prepare_data, run_linear
from complexndm_core.runs.folder import Run

FIT_WINDOWS = 2000      # training windows the linear start is fitted on (evenly spaced)


def _windows(params, split, P: int, L: int, rows=None):
    """``y_past (n, P*T)``, ``u (n, L, I)``, ``y (n, L, T)`` and the input-driven states
    ``z (n, L, N)`` (complex128, ``x_0 = 0``) of ``split``'s windows (``rows``: a subset)."""
    starts = split.starts if rows is None else split.starts[rows]
    y_past, u, y = (np.asarray(a, np.float64) for a in gather_windows(split.u_all, split.y_all, starts, P, L))
    fu = np.asarray(complex_mlp(params["fu"], jnp.asarray(u, jnp.float32)), np.complex128)   # (n, L, N)
    lam = eigenvalues_np(params["v_log"], params["theta_log"])
    z = np.empty_like(fu)
    x = np.zeros(fu[:, 0].shape, np.complex128)
    for t in range(L):
        x = lam * x + fu[:, t]
        z[:, t] = x
    return y_past, u, y, z


def _design(params, L: int) -> np.ndarray:
    """``Re(C (lambda^t - 1) x_0)`` as a real matrix on ``[Re x_0, Im x_0]``: ``(L*T, 2N)``."""
    c = np.asarray(params["C"]["w_re"], np.float64) + 1j * np.asarray(params["C"]["w_im"], np.float64)  # (N, T)
    lam = eigenvalues_np(params["v_log"], params["theta_log"])
    g = (lam[None, :] ** np.arange(1, L + 1)[:, None] - 1.0)[:, :, None] * c[None, :, :]     # (L, N, T)
    g = np.moveaxis(g, 2, 1).reshape(L * c.shape[1], c.shape[0])                              # (L*T, N)
    return np.concatenate([np.real(g), -np.imag(g)], axis=1)


def _estimate(params, y_past, z, x0_ri, T: int) -> np.ndarray:
    """The offset start's estimate ``y_0 + Re(C (lambda^t - 1) x_0) + Re(C z_t)``: ``(n, L, T)``."""
    c = np.asarray(params["C"]["w_re"], np.float64) + 1j * np.asarray(params["C"]["w_im"], np.float64)
    L = z.shape[1]
    start = (x0_ri @ _design(params, L).T).reshape(-1, L, T)
    return y_past[:, None, -T:] + start + np.real(z @ c)


def best_starts(params, y_past, z, y, T: int) -> np.ndarray:
    """Each window's least-squares ``[Re x_0, Im x_0]`` for the offset start: ``(n, 2N)``."""
    c = np.asarray(params["C"]["w_re"], np.float64) + 1j * np.asarray(params["C"]["w_im"], np.float64)
    rest = (y - y_past[:, None, -T:] - np.real(z @ c)).reshape(y.shape[0], -1)
    sol, *_ = np.linalg.lstsq(_design(params, y.shape[1]), rest.T, rcond=1e-6)
    return sol.T


def input_shares(params, u: np.ndarray, modes) -> dict:
    """The share of each input in what fu feeds ``modes``: ``rms |d fu_n / d u_i| * std(u_i)``,
    normalised over the inputs, by finite differences on a sample of rows."""
    rows = u.reshape(-1, u.shape[-1])[:: max(1, u.shape[0] * u.shape[1] // 4000)]
    base = np.asarray(complex_mlp(params["fu"], jnp.asarray(rows, jnp.float32)), np.complex128)[:, modes]
    std = rows.std(axis=0)
    size = []
    for i in range(rows.shape[1]):
        bumped = rows.copy()
        bumped[:, i] += 1e-2
        d = np.asarray(complex_mlp(params["fu"], jnp.asarray(bumped, jnp.float32)), np.complex128)[:, modes] - base
        size.append(np.sqrt(np.mean(np.abs(d / 1e-2) ** 2)) * std[i])
    size = np.asarray(size)
    return {name: float(v) for name, v in zip(INPUT_COLS, size / size.sum())}


def take_apart(run_dir) -> dict:
    """Every number of the module docstring for one run folder."""
    run = Run(run_dir)
    loaded = load_run(run)
    cfg, params, info = loaded.config, loaded.params, loaded.info
    P, L, T = cfg.prediction_length, cfg.estimation_length, cfg.n_targets
    data = prepare_data(cfg.replace(num_samples=0), {**info, "scales": loaded.scales}, scales=loaded.scales,
                        frame=loaded.frame)
    lam = eigenvalues_np(params["v_log"], params["theta_log"])[: cfg.n_unique]
    tau = -1.0 / np.log(np.abs(lam))
    slow = np.argsort(-tau)[:4]
    yp, u, y, z = _windows(params, data.test, P, L)
    fit_rows = np.linspace(0, data.train.num_windows - 1, min(FIT_WINDOWS, data.train.num_windows)).astype(int)
    yp_tr, _, y_tr, z_tr = _windows(params, data.train, P, L, fit_rows)
    x0_model = np.asarray(complex_mlp(params["f0"], jnp.asarray(yp, jnp.float32)), np.complex128)
    feats = lambda a: np.concatenate([a, np.ones((a.shape[0], 1))], axis=1)             # noqa: E731
    w, *_ = np.linalg.lstsq(feats(yp_tr), best_starts(params, yp_tr, z_tr, y_tr, T), rcond=None)
    est = {"model": _estimate(params, yp, z, np.concatenate([x0_model.real, x0_model.imag], axis=1), T),
           "best start": _estimate(params, yp, z, best_starts(params, yp, z, y, T), T),
           "linear start": _estimate(params, yp, z, feats(yp) @ w, T),
           "linear baseline": baseline_estimates(run_linear(run, cfg, info, frame=loaded.frame), data.test, P, L)
           ["linear"][0].astype(np.float64)}
    curves = {k: rmse_by_step(v * TEMPERATURE_SCALE, y * TEMPERATURE_SCALE) for k, v in est.items()}
    shares = mode_shares(params, np.concatenate([z.reshape(-1, z.shape[-1])]))
    motor = info.get("motor_seed", 0)
    return {"run": str(run_dir), "motor": motor, "yoke_tau_steps": yoke_time_constant(draw_motor(motor)) / cfg.dt_s,
            "slow_modes": [{"mode": int(n), "tau_steps": float(tau[n]), "phase_rad": float(np.angle(lam[n])),
                            "share": {t: float(shares[n, j] + shares[n + cfg.n_unique, j])
                                      for j, t in enumerate(TARGET_COLS)}} for n in slow],
            "fu_inputs_of_slow_modes": input_shares(params, u, np.concatenate([slow, slow + cfg.n_unique])),
            "rmse_by_k": {k: {t: [float(c[i, j]) for i in (0, L // 4 - 1, L // 2 - 1, L - 1)]
                              for j, t in enumerate(TARGET_COLS)} for k, c in curves.items()},
            "slope_mK": {k: {t: float(1e3 * s) for t, s in zip(TARGET_COLS, growth_slopes(c))} for k, c in curves.items()},
            "k": [1, L // 4, L // 2, L]}


def show(r: dict) -> None:
    print(f"{r['run']}: motor {r['motor']}, yoke time constant {r['yoke_tau_steps']:.0f} steps")
    for m in r["slow_modes"]:
        print(f"  mode {m['mode']:2d}: tau {m['tau_steps']:8.1f} steps, phase {m['phase_rad']:.4f} rad, share "
              + ", ".join(f"{t.replace('stator_', '')} {v:.2f}" for t, v in m["share"].items()))
    top = sorted(r["fu_inputs_of_slow_modes"].items(), key=lambda kv: -kv[1])[:5]
    print("  fu feeds the slow modes from: " + ", ".join(f"{k} {v:.2f}" for k, v in top))
    print(f"  RMSE (K) at k = {r['k']} and slope (mK/step):")
    for k, per in r["rmse_by_k"].items():
        print(f"    {k:16s} " + " | ".join(f"{t.replace('stator_', '')} " + " ".join(f"{v:.2f}" for v in vals)
                                          + f" ({r['slope_mK'][k][t]:+.2f})" for t, vals in per.items()))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    for run_dir in a.runs:
        r = take_apart(run_dir)
        print(json.dumps(r)) if a.json else show(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
