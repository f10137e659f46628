"""How far a sweep's eigenvalues moved from their ring prior, the paper's "the eigenvalues do not
significantly deviate from the bias introduced during initialization" decided over the models, and
the two regimes' Table IIs compared."""
from __future__ import annotations

import math

import numpy as np
from scipy import stats

from complexndm_core.model.eigen import THETA_LOG_MAX, V_MIN
from complexndm_core.readouts.analysis import ks_uniform
from complexndm_core.sweeps import claims
from complexndm_core.sweeps.paper import PHASES_PI, RINGS, ring_label

DRIFT_TOL = 1e-5     # slack of the wedge's bounds: a float32 start on a bound reads a few 1e-8 beyond it


def magnitude_phase_np(v_log, theta_log) -> tuple[np.ndarray, np.ndarray]:
    """``(|lambda|, theta)`` of the unique eigenvalues in float64, with ``eigen``'s guards: ``(n,)`` each."""
    nu = np.maximum(np.exp(np.asarray(v_log, np.float64)), V_MIN)
    return np.exp(-nu), np.exp(np.minimum(np.asarray(theta_log, np.float64), THETA_LOG_MAX))


def ring_drift(init: dict, learned: dict, r_min: float, r_max: float, max_phase: float) -> dict:
    """How far a model's eigenvalues moved from their ring prior; ``init`` and ``learned`` hold
    ``v_log`` and ``theta_log`` ``(n,)`` (the unique eigenvalues: a conjugate pair counts once).

    * ``in_wedge``: the share of learned eigenvalues still in the prior's wedge, ``r_min <= |lambda| <=
      r_max`` and ``0 <= theta <= max_phase`` (each bound with :data:`DRIFT_TOL` of slack);
      ``in_wedge_init`` the same at the start (1 for a model drawn from its prior);
    * ``moved_median`` / ``moved_max``: the median and largest ``|lambda_learned - lambda_init|``;
    * ``phase_drift_median`` / ``phase_drift_max``: of ``|theta_learned - theta_init|`` (radians);
    * ``radius_drift_median``: of ``|lambda|_learned - |lambda|_init`` (signed: > 0 moved outward);
    * ``ks_p_r2`` / ``ks_p_phase``: Kolmogorov-Smirnov p-values of the learned ``|lambda|^2`` against
      ``U(r_min^2, r_max^2)`` and the phase against ``U(0, max_phase)`` (:func:`analysis.ks_uniform`):
      uniform over models whose eigenvalues are still a sample of their prior.
    """
    r0, t0 = magnitude_phase_np(init["v_log"], init["theta_log"])
    r1, t1 = magnitude_phase_np(learned["v_log"], learned["theta_log"])
    inside = lambda r, t: ((r >= r_min - DRIFT_TOL) & (r <= r_max + DRIFT_TOL)
                           & (t <= max_phase * (1 + DRIFT_TOL)))
    moved = np.abs(r1 * np.exp(1j * t1) - r0 * np.exp(1j * t0))
    return {"n": int(r0.size), "in_wedge": float(np.mean(inside(r1, t1))), "in_wedge_init": float(np.mean(inside(r0, t0))),
            "moved_median": float(np.median(moved)), "moved_max": float(np.max(moved)),
            "phase_drift_median": float(np.median(np.abs(t1 - t0))), "phase_drift_max": float(np.max(np.abs(t1 - t0))),
            "radius_drift_median": float(np.median(r1 - r0)),
            "ks_p_r2": ks_uniform(r1 ** 2, r_min ** 2, r_max ** 2)[1], "ks_p_phase": ks_uniform(t1, 0.0, max_phase)[1]}


def eigen_params(params) -> dict:
    """``{"v_log", "theta_log"}`` of a parameter tree as lists (what a sweep's model record keeps)."""
    return {k: np.asarray(params[k], np.float64).tolist() for k in ("v_log", "theta_log")}


def drift_claim(models: list[dict], alpha: float = claims.ALPHA) -> dict | None:
    """The paper's "the eigenvalues do not significantly deviate from the bias introduced during
    initialization", decided over a sweep's models.

    Test: are the learned eigenvalues still a sample of their prior? Each model's Kolmogorov-Smirnov
    p-values of ``|lambda|^2`` and of the phase (:func:`ring_drift`) are uniform when they are, so
    Fisher's combination over the models (``scipy.stats.combine_pvalues``) tests every model at once;
    the claim is ``"rejected"`` when the combined p of either is below ``alpha`` (the eigenvalues moved
    off their ring), else ``"not rejected"``. This asks what the paper says (the distribution the
    prior introduced is still there), not only whether the eigenvalues left the wedge, which a
    contraction inside it would not show. Returns ``{"n_models", "in_wedge_mean", "in_wedge_min",
    "moved_median", "phase_drift_median", "p_r2", "p_phase", "verdict", "test"}``; ``None`` without drift.
    """
    d = [m["drift"] for m in models if m.get("drift") and m.get("failed_step") is None]
    if not d:
        return None
    combine = lambda key: float(stats.combine_pvalues([max(x[key], 1e-300) for x in d], method="fisher").pvalue)
    p_r2, p_phase = combine("ks_p_r2"), combine("ks_p_phase")
    return {"n_models": len(d), "in_wedge_mean": float(np.mean([x["in_wedge"] for x in d])),
            "in_wedge_min": float(np.min([x["in_wedge"] for x in d])),
            "moved_median": float(np.median([x["moved_median"] for x in d])),
            "moved_max": float(np.max([x["moved_max"] for x in d])),
            "phase_drift_median": float(np.median([x["phase_drift_median"] for x in d])),
            "p_r2": p_r2, "p_phase": p_phase, "verdict": "rejected" if min(p_r2, p_phase) < alpha else "not rejected",
            "test": "Kolmogorov-Smirnov against the prior per model, Fisher's combination over models"}


def drift_grid(models: list[dict]) -> dict:
    """Per Table II cell ``(3, 4)``: the mean share of eigenvalues in the wedge and the median of the
    models' median ``|lambda_learned - lambda_init|`` (``None`` where a cell has no drift)."""
    share, moved = [], []
    for phase in PHASES_PI:
        rs, rm = [], []
        for ring in RINGS:
            d = [m["drift"] for m in models if m.get("drift") and m.get("failed_step") is None
                 and m["phase_pi"] == phase and (m["r_min"], m["r_max"]) == tuple(ring)]
            rs.append(float(np.mean([x["in_wedge"] for x in d])) if d else None)
            rm.append(float(np.median([x["moved_median"] for x in d])) if d else None)
        share.append(rs), moved.append(rm)
    return {"in_wedge": share, "moved_median": moved}


def seed_tables(models: list[dict], key: str = "test_rmse_K") -> tuple[list[int], np.ndarray]:
    """``(seeds, tables (n_seeds, 12))``: each seed's Table II, cells row-major (phases, then rings),
    NaN where its model is missing or failed."""
    seeds = sorted({m["seed"] for m in models})
    cells = [(p, r) for p in PHASES_PI for r in RINGS]
    table = np.full((len(seeds), len(cells)), np.nan)
    for m in models:
        if m.get("failed_step") is None and m.get(key) is not None:
            table[seeds.index(m["seed"]), cells.index((m["phase_pi"], (m["r_min"], m["r_max"])))] = m[key]
    return seeds, table


def ring_effect(tables: np.ndarray) -> np.ndarray:
    """The ring's effect on a group of seeds' tables ``(..., n_seeds, 12)``: the log of the worst cell's
    over the best cell's mean RMSE over seeds (the means Table II shows), ``ln max - ln min`` of the
    cells' means: ``(...)``. A ratio, so that a regime's overall level does not count, only how much
    the cell decides."""
    means = np.nanmean(tables, axis=-2)
    return np.log(np.nanmax(means, axis=-1)) - np.log(np.nanmin(means, axis=-1))


def regime_contrast(prior: list[dict], learn: list[dict], seed: int = 0) -> dict:
    """Is the ring's effect (:func:`ring_effect`) larger in the ``prior`` regime's Table II than in the
    ``learn`` regime's? Seed s starts from the same initialisation in both regimes, so the test is
    paired: a one-sided permutation test that swaps the regime labels within each seed
    (:func:`claims.permutation_contrast`, ``paired=True``) over the seeds both regimes have. Adds
    ``seeds``, ``ratio_prior`` / ``ratio_learn`` (the worst cell's mean RMSE over the best's) and the
    ``verdict``."""
    seeds_p, a = seed_tables(prior)
    seeds_l, b = seed_tables(learn)
    both = sorted(set(seeds_p) & set(seeds_l))
    a, b = a[[seeds_p.index(s) for s in both]], b[[seeds_l.index(s) for s in both]]
    res = claims.permutation_contrast(a, b, ring_effect, alternative="greater", seed=seed, paired=True)
    return {**res, "seeds": both, "ratio_prior": math.exp(res["effect_x"]), "ratio_learn": math.exp(res["effect_y"]),
            "verdict": "holds" if res["p"] < claims.ALPHA else "not significant",
            "claim": "the ring decides more in the prior regime than in the learn regime (worst / best cell)"}


def regimes_lesson(summaries: dict, contrast: dict | None) -> str:
    """One paragraph, from the numbers, on what the two regimes' Table IIs teach. ``summaries``:
    regime -> results (``grid``, ``convergence``, ``claim_counts``, ``drift``); ``contrast``:
    :func:`regime_contrast` or ``None``."""
    parts = []
    for regime, res in summaries.items():
        g, conv, counts, drift = res["grid"], res.get("convergence") or {}, res.get("claim_counts") or {}, res.get("drift")
        cells = [(g["mean"][i][j], i, j) for i in range(len(PHASES_PI)) for j in range(len(RINGS))
                 if g["mean"][i][j] is not None]
        if not cells:
            continue
        (lo, i0, j0), (hi, i1, j1) = min(cells), max(cells)
        text = (f"In the {regime} regime the best cell is Φ = {PHASES_PI[i0]:g}π on {ring_label(RINGS[j0])} "
                f"({lo:.2f} K) and the worst Φ = {PHASES_PI[i1]:g}π on {ring_label(RINGS[j1])} ({hi:.2f} K, "
                f"{hi / lo:.1f}x the best, in mean RMSE over seeds); {conv.get('beat', '?')} of "
                f"{conv.get('n', '?')} models beat persistence and "
                f"{counts.get('holds', 0)} of {sum(counts.values()) if counts else 20} of the paper's orderings hold")
        if counts.get("reversed"):
            text += f" ({counts['reversed']} reversed)"
        if drift:
            text += (f"; {100 * drift['in_wedge_mean']:.0f} % of the eigenvalues are still in their wedge "
                     f"(median move {drift['moved_median']:.3f}), and the paper's \"do not significantly deviate\" "
                     f"is {drift['verdict']} ({claims.p_text(min(drift['p_r2'], drift['p_phase']))})")
        parts.append(text + ".")
    if contrast:
        parts.append(f"The ring decides {'more' if contrast['ratio_prior'] > contrast['ratio_learn'] else 'less'} "
                     f"when the eigenvalues stay near it: the worst cell {contrast['ratio_prior']:.1f}x the best in the "
                     f"prior regime against {contrast['ratio_learn']:.1f}x in the learn regime (permutation test paired "
                     f"over seeds, {claims.p_text(contrast['p'])}: {contrast['verdict']}).")
        if contrast["verdict"] == "holds":
            parts.append("So the prior is the model's memory while the eigenvalues stay on their ring, and "
                         "training repairs a poor ring once they may learn.")
    return " ".join(parts)
