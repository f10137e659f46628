"""What a trained run is reported with: one row per eigenvalue (magnitude, phase, time constant,
period, how far it moved, its share in each temperature), a plain statement of stability, the
metrics of a whole-profile estimate, and the paper's Table III for reference.

Pure numpy on top of ``analysis`` and ``diagnostics``; the explorer's pages and the CLI share it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from complexndm_core.data.frames import TARGET_COLS, to_celsius
from complexndm_core.model.eigen import eigenvalues
from complexndm_core.model.metrics import error_metrics
from complexndm_core.readouts.analysis import describe_eigenvalues
from complexndm_core.readouts.diagnostics import ProfileEstimate, eigen_movement, mode_contributions, mode_shares


@dataclass(frozen=True)
class Reference:
    """One row of the paper's Table III (measured on the real Kaggle PMSM data set)."""
    method: str
    rmse_K: float
    mse_K2: float
    linf_K: float
    params: str                       # as printed: "8,032", ">850k"
    rmse_sd: float | None = None      # the ± of complexNDM (six seeds)
    mse_sd: float | None = None
    linf_sd: float | None = None


# Table III of the paper: test profiles 65 and 72 of the real data set (not the simulated bench).
TABLE_III: tuple[Reference, ...] = (
    Reference("MLP (Kirchgässner et al. 2021)", 2.36, 5.58, 14.3, "1,380"),
    Reference("OLS (Kirchgässner et al. 2021)", 2.11, 4.47, 9.85, "328"),
    Reference("CNN (Kirchgässner et al. 2020)", 2.10, 4.43, 15.5, "4,916"),
    Reference("LPTN (Wallscheid et al. 2016)", 1.91, 3.64, 7.37, "34"),
    Reference("TNN (Small) (Kirchgässner et al. 2023)", 1.78, 3.18, 5.84, "64"),
    Reference("TNN (HPO) (Kirchgässner et al. 2023)", 1.69, 2.87, 6.02, "1,525"),
    Reference("RNN (Kirchgässner et al. 2021)", 1.74, 3.02, 9.10, ">850k"),
    Reference("TCN (Kirchgässner et al. 2021)", 1.31, 1.72, 7.04, ">320k"),
    Reference("pfNDM (Liao et al. 2025)", 0.95, 0.91, 6.59, "15.2k"),
    Reference("complexNDM (the paper)", 1.03, 1.07, 5.63, "8,032", 0.04, 0.08, 0.63),
)
COMPLEXNDM_REFERENCE = TABLE_III[-1]


def stability_statement(spectral_radius: float) -> str:
    """One plain sentence on stability from ``rho = max |lambda|`` (paper section III-B, Theorem 1)."""
    rho = float(spectral_radius)
    if not math.isfinite(rho):
        return f"The spectral radius is {rho}: the eigenvalues are not finite, so stability is undefined."
    if rho < 1.0:
        return (f"Stable: the spectral radius ρ = max |λ| = {rho:.4f} is below 1, so every hidden state decays "
                f"without input (|λ|^t → 0); complexNDM's parameterisation keeps it there by construction.")
    if rho == 1.0:
        return f"Marginally stable: ρ = {rho:.4f}, a mode on the unit circle neither decays nor grows."
    return f"Unstable: ρ = {rho:.4f} is above 1, so at least one hidden state grows without bound."


def eigen_rate_statement(eigen_lr_scale: float, magnitudes) -> str:
    """One sentence on where a run's eigenvalues may go, from the factor on their learning rate
    (``Config.eigen_lr_scale``) and their learned ``magnitudes (n,)``: the paper trains them at the
    rate of the rest, and its Fig. 7 finds them below but close to 1; the learn recipe (the Paper
    experiments page's learn regime) lets them learn faster, and they move further."""
    scale, low = float(eigen_lr_scale), float(np.min(magnitudes))
    span = f"this run's learned |λ| go down to {low:.2f}"
    if scale > 1.0:
        return (f"That sentence is about the paper's training, with the eigenvalues at the rate of the rest. This "
                f"run trains them at {scale:g}x that rate (the learn recipe, the learn regime of the Paper "
                f"experiments page), so they move to where the motor's dynamics are: {span}.")
    if scale < 1.0:
        return (f"This run trains its eigenvalues at {scale:g}x the rate of the rest (the prior regime of the Paper "
                f"experiments page): they stay near their initial ring, as the paper's do; {span}.")
    return f"This run trains its eigenvalues at the rate of the rest, as the paper does; {span}."


def eigen_rows(init_params, params, dt_s: float, states: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """One row per eigenvalue of a run (all ``n_state``, ordered ``[lambda, conj(lambda)]``).

    Columns (numpy ``(n_state,)``): ``index``, ``pair`` (index of the conjugate partner),
    ``re``, ``im``, ``magnitude``, ``phase_deg``, ``phase_pi``, ``tau_s``, ``period_s`` (of the
    learned eigenvalue), ``magnitude_init``, ``phase_pi_init``, ``moved`` (``|lambda - lambda_init|``),
    ``d_magnitude``, ``d_phase_pi``; with ``states`` (complex ``(T, n_state)`` over a profile)
    also ``share_<target>`` for every target: ``diagnostics.mode_shares``, summing to 1 per target.
    """
    lam0 = np.asarray(eigenvalues(init_params["v_log"], init_params["theta_log"]))
    lam = np.asarray(eigenvalues(params["v_log"], params["theta_log"]))
    n = lam.shape[0]
    half = n // 2
    now, was = describe_eigenvalues(lam, dt_s), describe_eigenvalues(lam0, dt_s)
    out = {"index": np.arange(n), "pair": (np.arange(n) + half) % n,
           **{k: now[k] for k in ("re", "im", "magnitude", "phase_deg", "phase_pi", "tau_s", "period_s")},
           "magnitude_init": was["magnitude"], "phase_pi_init": was["phase_pi"],
           "moved": eigen_movement(init_params, params),
           "d_magnitude": now["magnitude"] - was["magnitude"], "d_phase_pi": now["phase_pi"] - was["phase_pi"]}
    if states is not None:
        shares = mode_shares(params, states)
        for k, name in enumerate(TARGET_COLS[:shares.shape[1]]):
            out[f"share_{name}"] = shares[:, k]
    return out


def contributions_kelvin(params, states: np.ndarray, scales) -> np.ndarray:
    """Each state's term in each temperature, ``Re(C[n, k] x_n(t))`` in K: real ``(T, n_state, n_targets)``.

    Summed over the states it is the estimate in °C (a difference of 1 °C is 1 K)."""
    c = mode_contributions(params, states)                                     # normalised units
    return np.asarray(to_celsius(c, scales))


def profile_metrics(estimate: ProfileEstimate, scales, tiled_only: bool = True) -> dict:
    """Table III metrics (RMSE K, MSE K², l_inf K; overall and per target) of a whole-profile estimate.

    ``tiled_only`` leaves out the extra end-aligned window (``estimate.tail_start`` on), as the test
    split's windows do. Raises ``ValueError`` when no step is estimated.
    """
    y_hat = np.asarray(to_celsius(np.asarray(estimate.y_hat, np.float64), scales))
    y = np.asarray(to_celsius(np.asarray(estimate.y, np.float64), scales))
    keep = np.isfinite(y_hat).all(axis=1)
    if tiled_only and estimate.tail_start is not None:
        keep[estimate.tail_start:] = False
    if not keep.any():
        raise ValueError("the estimate covers no step of the profile")
    return {**error_metrics(y_hat[keep], y[keep], TARGET_COLS), "n_steps": int(keep.sum())}


def losing_targets(metrics: dict, baselines: dict) -> list[tuple[str, str, float, float]]:
    """Every ``(target, baseline, model RMSE K, baseline RMSE K)`` where a baseline's RMSE on the
    same windows is lower than the model's, in target then baseline order. ``metrics`` and each of
    ``baselines`` (name -> metrics) carry ``per_target[target]["rmse_K"]``."""
    return [(t, name, m["rmse_K"], b["per_target"][t]["rmse_K"]) for t, m in metrics["per_target"].items()
            for name, b in baselines.items() if b["per_target"][t]["rmse_K"] < m["rmse_K"]]


def baseline_verdict(metrics: dict, baselines: dict) -> str:
    """One sentence on how the model stands against the baselines (name -> metrics on the same
    windows): over all targets, and naming every target where a baseline beats it."""
    overall = [n for n, b in baselines.items() if b["test_rmse_K"] <= metrics["test_rmse_K"]]
    text = ("better than " + ("both baselines" if len(baselines) == 2 else "every baseline") if not overall
            else "no better than " + " or ".join(overall)) + " over all targets"
    losses = losing_targets(metrics, baselines)
    if not losses:
        return text + ", and on every target"
    return text + "; it loses " + "; ".join(f"on {t} to {n} ({m:.2f} K against {b:.2f} K)" for t, n, m, b in losses)
