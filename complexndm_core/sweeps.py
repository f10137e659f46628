"""The paper's experiments, each as many models trained together (:func:`multi.train_many`).

* ``table2``: Table II, the initial eigenvalue ring: max phase ``Phi`` in (0.1 pi, 0.5 pi, pi) by
  magnitude range ``[r_min, r_max]`` in ([0, 0.5], [0, 1], [0.5, 1], [0.9, 1]), test RMSE (K) mean
  and standard deviation over seeds.
* ``smooth-q``: Fig. 9, the smoothness ablation: ``Q = 0`` against ``Q = 0.1`` over seeds, the test
  MSE (K^2) of each model, their mean and variance, and Gaussian KDE curves (Scott's bandwidth).

Spread is the sample standard deviation / variance (``ddof = 1``); the paper does not say which it used.

Budgets (:data:`BUDGETS`) and regimes (:data:`REGIMES`). A budget names a recipe and the fields it
sets on ``Config()``: ``default`` is the learn recipe's plan (:func:`recipe.plan`) for the data's
training windows (every window: ``num_samples = 0``; on the 20 h bench 5 epochs at batch 16, peak
lr 1e-2, the scaled start of fu, the first 2 epochs on each window's first 8 steps, 3,005 steps a
model); ``paper`` is ``Config()`` itself (Table IV: 300 epochs, batch 1024, 200k windows, peak lr
2e-4, for a GPU); ``tiny`` is for tests. A regime is one word that says what the eigenvalues may do,
set as if the user had set it, so the recipe plans the rest around it and the two regimes differ in
nothing else:

* ``prior``: the eigenvalues at a tenth of the rate of the rest (``eigen_lr_scale = 0.1``). They stay
  on their ring, and the ring is the model's memory and its dynamics: a ring that forgets over the
  window ([0, 0.5]: ``0.5^128``) or turns through radians over it (large phases) does worse, as in
  the paper's Table II. A tenth rather than the paper's single rate because, with the learn
  recipe's exact start, both converge, but only at a tenth do the eigenvalues stay in their wedge
  and the table keep the paper's orderings (``docs/recipe.md``, "The prior regime's rate").
* ``learn``: the recipe's own choice, the eigenvalues at 10x the rate of the rest. Training moves
  them to where the motor's dynamics are and repairs a poor ring: the ring decides little.

The README's sweeps section has both regimes' Table II (``results/sweeps/``).

:func:`ring_drift` measures for every model how far its eigenvalues moved from their ring, and
:func:`drift_claim` decides the paper's "the eigenvalues do not significantly deviate from the bias
introduced during initialization" in each regime. :func:`convergence` names every model that does
not beat persistence; its loss curve is kept.

Seeds (:class:`SweepKind`'s ``seeds``): 8 for Table II (the smallest one-sided Mann-Whitney p of 8
against 8 is 1/12870) and 16 for Fig. 9, paired: a seed's ``Q = 0`` and ``Q = 0.1`` models have the same
initialisation and batch order (``multi.train_many`` draws both from the model's ``seed``).

A sweep writes its run folder: ``results.json`` (kind, budget, regime, base config, data record,
device, the persistence and linear baselines on the test windows, every model's per-model fields,
Table III test metrics, validation and loss curves, its ratios to both baselines, its initial and
learned eigenvalue parameters and their drift, the grid or the Q distributions, the paper's numbers,
the orderings, the paper's claims tested (:mod:`claims`), the drift claim, the convergence, wall and
step times), rewritten after each chunk of models so a long sweep can be watched, and
``status.json``; with ``run_root``, every model's run folder too (:func:`write_model_run`).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import jax
import numpy as np
from scipy import stats

from complexndm_core import baselines, claims, multi, recipe, runs
from complexndm_core.analysis import ks_uniform
from complexndm_core.config import Config
from complexndm_core.eigen import THETA_LOG_MAX, V_MIN
from complexndm_core.experiment import prepare_data
from complexndm_core.model import init_params
from complexndm_core.sharding import device_info
from complexndm_core.step import epoch_plan
from complexndm_core.train import Callback

PHASES_PI = (0.1, 0.5, 1.0)                                   # Table II rows: max phase / pi
RINGS = ((0.0, 0.5), (0.0, 1.0), (0.5, 1.0), (0.9, 1.0))      # Table II columns: [r_min, r_max]
QS = (0.0, 0.1)                                               # Fig. 9: smoothness weights compared
SCHEMA = 2

# Paper Table II: test RMSE (K), mean and std over seeds; rows PHASES_PI, columns RINGS.
PAPER_TABLE2 = {
    0.1: ((5.69, 0.21), (1.77, 0.21), (1.28, 0.13), (1.03, 0.04)),
    0.5: ((6.16, 0.49), (3.89, 1.30), (3.68, 1.43), (2.37, 0.95)),
    1.0: ((6.79, 1.07), (4.82, 1.63), (4.31, 1.69), (3.25, 1.48)),
}
# Paper Fig. 9 / section IV-C: test MSE (K^2) over 6 seeds.
PAPER_FIG9 = {0.1: {"mean": 1.07, "var": 0.0064}, 0.0: {"mean": 1.18, "var": 0.0081}}

# A budget: the recipe that plans it and the fields it sets on Config(). "paper" is Config() itself.
BUDGETS = {
    "default": ("learn", {"num_samples": 0}),
    "paper": ("paper", {}),
    "tiny": ("paper", {"epochs": 1, "batch_size": 16, "num_samples": 48, "estimation_length": 16, "hidden_size": 8,
                       "n_state": 8, "peak_lr": 3e-3, "mode": "serial"}),   # serial: compiles fastest at this size
}
PRIOR_EIGEN_LR_SCALE = 0.1          # the prior regime's eigenvalue rate: a tenth of the rest's (see the module docstring)
# A regime: the fields it sets, as if the user had set them (the recipe plans the rest around them).
REGIMES = {"prior": {"eigen_lr_scale": PRIOR_EIGEN_LR_SCALE}, "learn": {}}
REGIME_HELP = {
    "prior": f"the learn recipe's plan with the eigenvalues at {PRIOR_EIGEN_LR_SCALE:g}x the rate of the rest, so that "
             "they stay near their initial ring and the ring decides",
    "learn": f"the learn recipe's plan: the eigenvalues at {recipe.EIGEN_LR_SCALE:g}x the rate of the rest, so that "
             "training moves them to where the motor's dynamics are",
}
LOSS_POINTS = 200    # points of each model's stored loss curve


# --------------------------------------------------------------------------- configs

def check_regime(regime: str) -> None:
    if regime not in REGIMES:
        raise ValueError(f"regime must be one of {', '.join(REGIMES)} (got {regime!r})")


def data_config(budget: str = "default", **changes) -> Config:
    """The fields of a budget that shape its data (``num_samples``, ``L``, ``P``, ...) on ``Config()``,
    before any recipe: what :func:`experiment.prepare_data` needs to count the training windows."""
    if budget not in BUDGETS:
        raise ValueError(f"budget must be one of {', '.join(BUDGETS)} (got {budget!r})")
    return Config().replace(**{**BUDGETS[budget][1], **changes})


def budget_plan(budget: str, n_windows: int, regime: str = "learn", **changes) -> recipe.Plan:
    """The plan (:func:`recipe.plan`) of ``budget`` in ``regime`` for ``n_windows`` training windows:
    the budget's fields, the regime's and ``changes`` (explicit flags) count as set by the user."""
    check_regime(regime)
    config = data_config(budget, **{**REGIMES[regime], **changes})
    name, fields = BUDGETS[budget]
    return recipe.plan(config, n_windows, name, user_set={*fields, *REGIMES[regime], *changes})


def budget_config(budget: str = "default", n_windows: int | None = None, regime: str = "learn", **changes) -> Config:
    """The configuration :func:`budget_plan` gives; ``n_windows`` may be left out for a budget of the
    paper recipe (which keeps every value as given)."""
    if n_windows is None:
        if budget in BUDGETS and BUDGETS[budget][0] != "paper":
            raise ValueError(f"the {budget} budget's plan needs the number of training windows")
        check_regime(regime)
        return data_config(budget, **{**REGIMES[regime], **changes})
    return budget_plan(budget, n_windows, regime, **changes).config


def _seeds(seeds) -> list[int]:
    seeds = [int(seeds)] if isinstance(seeds, (int, np.integer)) else [int(s) for s in seeds]
    if not seeds:
        raise ValueError("need at least one seed")
    return seeds


def seed_list(n: int, first: int = 0) -> list[int]:
    """``n`` seeds ``first, first + 1, ...``; ``n`` must be at least 1."""
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"--seeds must be a positive integer (got {n!r})")
    return list(range(first, first + n))


def table2_configs(base: Config, seeds) -> list[tuple[Config, dict]]:
    """One config per seed, phase and ring, seed-major, with its labels ``{seed, phase_pi, r_min, r_max}``."""
    out = []
    for seed in _seeds(seeds):
        for phase in PHASES_PI:
            for lo, hi in RINGS:
                out.append((base.replace(seed=seed, max_phase=phase * math.pi, r_min=lo, r_max=hi),
                            {"seed": seed, "phase_pi": phase, "r_min": lo, "r_max": hi}))
    return out


def smooth_q_configs(base: Config, seeds, qs=QS) -> list[tuple[Config, dict]]:
    """One config per seed and ``Q`` (the ring stays the base's, Table IV), labels ``{seed, smooth_q}``."""
    return [(base.replace(seed=seed, smooth_q=float(q)), {"seed": seed, "smooth_q": float(q)})
            for seed in _seeds(seeds) for q in qs]


# --------------------------------------------------------------------------- statistics

def scott_bandwidth(samples) -> float:
    """Scott's rule for a 1-D Gaussian KDE: ``std(samples, ddof=1) * n^(-1/5)``."""
    x = np.asarray(samples, np.float64).ravel()
    if x.size < 2:
        raise ValueError("Scott's bandwidth needs at least two samples")
    return float(np.std(x, ddof=1) * x.size ** (-0.2))


def gaussian_kde(samples, grid, bandwidth: float | None = None) -> np.ndarray:
    """Gaussian kernel density estimate of 1-D ``samples (n,)`` at ``grid (m,)``:
    ``mean_i N(grid; samples_i, h^2)``, ``h`` = ``bandwidth`` or :func:`scott_bandwidth`. Returns ``(m,)``."""
    x = np.asarray(samples, np.float64).ravel()
    g = np.asarray(grid, np.float64)
    h = scott_bandwidth(x) if bandwidth is None else float(bandwidth)
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"the KDE bandwidth must be > 0 (got {h!r}; are all samples equal?)")
    z = (g[..., None] - x) / h
    return np.mean(np.exp(-0.5 * z * z), axis=-1) / (h * math.sqrt(2.0 * math.pi))


def kde_curve(samples, n_points: int = 200, pad: float = 3.0, log: bool = False) -> dict:
    """``{"x", "y", "bandwidth", "log"}``: the KDE on ``n_points`` points spanning the samples +- ``pad``
    bandwidths (empty lists when fewer than two distinct finite samples).

    ``log=True`` (for positive samples such as an MSE) estimates the density of ``z = ln x`` and
    returns that of ``x``, ``f(x) = g(ln x) / x`` on ``x = exp(z)``: it is zero at ``x <= 0`` and
    integrates to one over ``x > 0``; ``bandwidth`` is then ``z``'s."""
    x = np.asarray(samples, np.float64)
    x = x[np.isfinite(x)]
    if log:
        if np.any(x <= 0):
            raise ValueError("a log-scale KDE needs positive samples")
        x = np.log(x)
    if x.size < 2 or np.ptp(x) == 0:
        return {"x": [], "y": [], "bandwidth": None, "log": log}
    h = scott_bandwidth(x)
    grid = np.linspace(x.min() - pad * h, x.max() + pad * h, n_points)
    y = gaussian_kde(x, grid, h)
    if log:
        grid = np.exp(grid)
        y = y / grid
    return {"x": grid.tolist(), "y": y.tolist(), "bandwidth": h, "log": log}


def _mean_std(values) -> dict:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], np.float64)
    return {"mean": float(v.mean()) if v.size else None, "std": float(v.std(ddof=1)) if v.size > 1 else None,
            "n": int(v.size)}


def table2_grid(models: list[dict]) -> dict:
    """Mean and std of test RMSE (K) over seeds in each Table II cell.

    Returns ``{"phases_pi", "rings", "mean", "std", "n", "beat"}``; ``mean``/``std``/``n``/``beat`` are
    ``(3, 4)`` nested lists (rows phases, columns rings; ``None`` where a cell has no finite model);
    ``beat`` counts the cell's models that beat persistence (0 where models lack ``persistence_ratio``)."""
    mean, std, n, beat = [], [], [], []
    for phase in PHASES_PI:
        rm, rs, rn, rb = [], [], [], []
        for ring in RINGS:
            s = _mean_std(cell_values(models, phase, ring))
            ratios = cell_values(models, phase, ring, "persistence_ratio") if all(
                "persistence_ratio" in m for m in models) else []
            rm.append(s["mean"]), rs.append(s["std"]), rn.append(s["n"]), rb.append(sum(r < 1 for r in ratios))
        mean.append(rm), std.append(rs), n.append(rn), beat.append(rb)
    return {"phases_pi": list(PHASES_PI), "rings": [list(r) for r in RINGS], "mean": mean, "std": std, "n": n,
            "beat": beat}


def smooth_q_summary(models: list[dict]) -> dict:
    """Per ``Q``: every model's test MSE (K^2), their mean and variance (``ddof = 1``) and the KDE curve."""
    out = {}
    for q in sorted({m["smooth_q"] for m in models}):
        mses = [m["test_mse_K2"] for m in models if m["smooth_q"] == q and m.get("failed_step") is None]
        v = np.asarray([x for x in mses if math.isfinite(x)], np.float64)
        out[f"{q:g}"] = {"smooth_q": q, "mse_K2": mses, "mean": float(v.mean()) if v.size else None,
                         "var": float(v.var(ddof=1)) if v.size > 1 else None, "kde": kde_curve(v, log=True)}
    return out


def _le_chain(values) -> bool | None:
    vals = [v for v in values]
    if any(v is None for v in vals):
        return None
    return all(a <= b for a, b in zip(vals, vals[1:]))


def table2_orderings(grid: dict) -> dict:
    """The paper's readings of Table II, checked on a grid (``None`` where a cell is missing):

    * ``best_is_small_phase_high_ring``: the lowest mean RMSE is at 0.1 pi, [0.9, 1];
    * ``phase_worse_mean_rings`` / ``phase_worse_std_rings``: for how many of the 4 rings mean / std
      grow with the phase (0.1 pi <= 0.5 pi <= pi);
    * ``small_phase_best_rings``: for how many rings 0.1 pi has a lower mean than both larger phases;
    * ``r_max_half_worst_phases``: for how many of the 3 phases [0, 0.5] has the highest mean;
    * ``r_min_better_phases``: for how many phases the mean falls as r_min rises with r_max = 1
      ([0, 1] >= [0.5, 1] >= [0.9, 1]).
    """
    mean, std = grid["mean"], grid["std"]
    flat = [(mean[i][j], i, j) for i in range(len(PHASES_PI)) for j in range(len(RINGS)) if mean[i][j] is not None]
    best = min(flat)[1:] if flat else None
    cols = range(len(RINGS))
    phase_mean = [_le_chain([mean[i][j] for i in range(len(PHASES_PI))]) for j in cols]
    phase_std = [_le_chain([std[i][j] for i in range(len(PHASES_PI))]) for j in cols]
    small_best = [None if any(mean[i][j] is None for i in range(len(PHASES_PI)))
                  else mean[0][j] < min(mean[i][j] for i in range(1, len(PHASES_PI))) for j in cols]
    half_worst = [None if any(v is None for v in row) else row[0] == max(row) for row in mean]
    r_min_better = [_le_chain([row[3], row[2], row[1]]) for row in mean]
    return {"best_cell": None if best is None else {"phase_pi": PHASES_PI[best[0]], "ring": list(RINGS[best[1]])},
            "best_is_small_phase_high_ring": None if best is None else best == (0, 3),
            "phase_worse_mean_rings": sum(bool(x) for x in phase_mean), "phase_worse_std_rings": sum(bool(x) for x in phase_std),
            "small_phase_best_rings": sum(bool(x) for x in small_best),
            "r_max_half_worst_phases": sum(bool(x) for x in half_worst),
            "r_min_better_phases": sum(bool(x) for x in r_min_better), "of_rings": len(RINGS), "of_phases": len(PHASES_PI)}


def smooth_q_paired(models: list[dict]) -> tuple[list[int], np.ndarray, np.ndarray]:
    """``(seeds, mse_q01 (n,), mse_q0 (n,))``: the test MSEs (K^2) of the seeds that have a finished
    ``Q = 0.1`` and ``Q = 0`` model. A seed's two models share initialisation and batch order
    (:func:`smooth_q_configs` gives both the seed's ``seed``), so they are pairs."""
    by = {}
    for m in models:
        if m.get("failed_step") is None and math.isfinite(m["test_mse_K2"]):
            by.setdefault(m["seed"], {})[m["smooth_q"]] = m["test_mse_K2"]
    seeds = sorted(s for s, v in by.items() if 0.1 in v and 0.0 in v)
    return seeds, np.asarray([by[s][0.1] for s in seeds]), np.asarray([by[s][0.0] for s in seeds])


def smooth_q_pairs(models: list[dict]) -> dict:
    """The paired comparison in counts: ``pairs`` (seeds with both ``Q``), ``q01_better_pairs`` (seeds
    where ``Q = 0.1`` has the lower MSE) and ``mean_diff_mse_K2`` (mean of ``MSE(Q=0.1) - MSE(Q=0)``;
    ``None`` without pairs)."""
    _, a, b = smooth_q_paired(models)
    diffs = a - b
    return {"pairs": int(diffs.size), "q01_better_pairs": int(np.sum(diffs < 0)),
            "mean_diff_mse_K2": float(np.mean(diffs)) if diffs.size else None}


def smooth_q_orderings(summary: dict, models: list[dict] | None = None) -> dict:
    """Whether ``Q = 0.1`` beats ``Q = 0`` in mean and in variance of the test MSE (``None`` if
    missing), and with ``models`` the paired comparison of :func:`smooth_q_pairs`."""
    a, b = summary.get("0.1"), summary.get("0")
    pairs = smooth_q_pairs(models) if models is not None else {}
    if not a or not b:
        return {"q01_lower_mean": None, "q01_lower_var": None, **pairs}
    lower = lambda x, y: None if x is None or y is None else x < y
    return {"q01_lower_mean": lower(a["mean"], b["mean"]), "q01_lower_var": lower(a["var"], b["var"]), **pairs}


# --------------------------------------------------------------------------- the paper's claims, tested

# Table II's readings (paper section IV-B), each "the first beats the second" in test RMSE:
# r_max = 0.5 is the poorest ring; with r_max = 1 a larger r_min is better; a larger phase is worse.
RING_CLAIMS = (((0.0, 1.0), (0.0, 0.5)), ((0.5, 1.0), (0.0, 1.0)), ((0.9, 1.0), (0.5, 1.0)), ((0.9, 1.0), (0.0, 1.0)))
PHASE_CLAIMS = ((0.1, 0.5), (0.5, 1.0))


def _ring_label(ring) -> str:
    return f"[{ring[0]:g}, {ring[1]:g}]"


def cell_values(models: list[dict], phase_pi: float, ring, key: str = "test_rmse_K") -> list[float]:
    """``key`` of every finished model of one Table II cell (its seeds)."""
    return [m[key] for m in models if m.get("failed_step") is None and m["phase_pi"] == phase_pi
            and (m["r_min"], m["r_max"]) == tuple(ring)]


def _with_readings(rows: list[dict]) -> list[dict]:
    """Add each row's ``reading`` ("holds (p = ...)", ...) and ``p_bh`` (Benjamini-Hochberg over the rows)."""
    for r, q in zip(rows, claims.adjusted([r["result"]["p"] if r["result"] else None for r in rows])):
        r["p_bh"] = q
        r["reading"] = claims.reading(r["result"])
    return rows


def _cell_claim(claim: str, family: str, better: tuple, worse: tuple, models: list[dict]) -> dict:
    """One claim that the Table II cell ``better = (phase_pi, ring)`` beats the cell ``worse``."""
    return {"claim": claim, "family": family,
            "better": {"phase_pi": better[0], "ring": list(better[1])},
            "worse": {"phase_pi": worse[0], "ring": list(worse[1])},
            "result": claims.compare_independent(cell_values(models, *better), cell_values(models, *worse))}


def table2_claims(models: list[dict]) -> list[dict]:
    """Every ordering the paper reads off Table II, tested over seeds (one-sided Mann-Whitney U on test
    RMSE, :func:`claims.compare_independent`): per phase, the :data:`RING_CLAIMS`; per ring, the
    :data:`PHASE_CLAIMS`. Rows ``{"claim", "family", "better", "worse", "result", "reading", "p_bh"}``."""
    rows = [_cell_claim(f"{_ring_label(better)} beats {_ring_label(worse)} at Φ = {phase:g}π", "ring",
                        (phase, better), (phase, worse), models)
            for phase in PHASES_PI for better, worse in RING_CLAIMS]
    rows += [_cell_claim(f"Φ = {better:g}π beats Φ = {worse:g}π on {_ring_label(ring)}", "phase",
                         (better, ring), (worse, ring), models)
             for ring in RINGS for better, worse in PHASE_CLAIMS]
    return _with_readings(rows)


def smooth_q_claims(models: list[dict]) -> list[dict]:
    """Fig. 9's two claims over paired seeds: ``Q = 0.1`` gives a lower test MSE (one-sided Wilcoxon
    signed-rank, :func:`claims.compare_paired`) and a smaller variance of it (Pitman-Morgan,
    :func:`claims.compare_paired_variance`). Rows as :func:`table2_claims`'."""
    seeds, a, b = smooth_q_paired(models)
    pair = {"smooth_q": 0.1, "seeds": seeds}, {"smooth_q": 0.0, "seeds": seeds}
    return _with_readings([
        {"claim": "Q = 0.1 gives a lower test MSE than Q = 0 (paired by seed)", "family": "mean",
         "better": pair[0], "worse": pair[1], "result": claims.compare_paired(a, b)},
        {"claim": "Q = 0.1 gives a smaller variance of the test MSE than Q = 0", "family": "variance",
         "better": pair[0], "worse": pair[1], "result": claims.compare_paired_variance(a, b)}])


LABELS = ("seed", "phase_pi", "r_min", "r_max", "smooth_q")


def convergence(models: list[dict]) -> dict:
    """Which models beat persistence on the test windows (``persistence_ratio < 1``): ``{"n", "beat",
    "rate", "failed"}``, ``failed`` listing each other model's labels, ratio and ``failed_step``."""
    failed = [{**{k: m[k] for k in LABELS if k in m}, "persistence_ratio": m.get("persistence_ratio"),
               "test_rmse_K": m.get("test_rmse_K"), "failed_step": m.get("failed_step")}
              for m in models if not (m.get("failed_step") is None and (m.get("persistence_ratio") or math.inf) < 1)]
    n = len(models)
    return {"n": n, "beat": n - len(failed), "rate": (n - len(failed)) / n if n else None, "failed": failed}


def failed_by_cell(failed: list[dict]) -> list[dict]:
    """:func:`convergence`'s failed models grouped by their labels but the seed, in first-seen order:
    ``{<labels>, "seeds": [...], "ratio": (lowest, highest persistence_ratio)}`` each."""
    cells: dict[tuple, dict] = {}
    for f in failed:
        labels = {k: f[k] for k in LABELS[1:] if f.get(k) is not None}
        cell = cells.setdefault(tuple(labels.items()), {**labels, "seeds": [], "ratios": []})
        cell["seeds"].append(f.get("seed"))
        if f.get("persistence_ratio") is not None:
            cell["ratios"].append(f["persistence_ratio"])
    return [{**{k: v for k, v in c.items() if k != "ratios"},
             "ratio": (min(c["ratios"]), max(c["ratios"])) if c["ratios"] else None} for c in cells.values()]


# --------------------------------------------------------------------------- drift from the ring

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


# --------------------------------------------------------------------------- the regimes compared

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
    over the best cell's error, ``max - min`` of the cells' means of ``ln RMSE`` over seeds: ``(...)``.
    A ratio, so that a regime's overall level does not count, only how much the cell decides."""
    means = np.nanmean(np.log(tables), axis=-2)
    return np.nanmax(means, axis=-1) - np.nanmin(means, axis=-1)


def regime_contrast(prior: list[dict], learn: list[dict], seed: int = 0) -> dict:
    """Is the ring's effect (:func:`ring_effect`) larger in the ``prior`` regime's Table II than in the
    ``learn`` regime's? Seed s starts from the same initialisation in both regimes, so the test is
    paired: a one-sided permutation test that swaps the regime labels within each seed
    (:func:`claims.permutation_contrast`, ``paired=True``) over the seeds both regimes have. Adds
    ``seeds``, ``ratio_prior`` / ``ratio_learn`` (worst over best cell) and the ``verdict``."""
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
        text = (f"In the {regime} regime the best cell is Φ = {PHASES_PI[i0]:g}π on {_ring_label(RINGS[j0])} "
                f"({lo:.2f} K) and the worst Φ = {PHASES_PI[i1]:g}π on {_ring_label(RINGS[j1])} ({hi:.2f} K, "
                f"{hi / lo:.1f}x); {conv.get('beat', '?')} of {conv.get('n', '?')} models beat persistence and "
                f"{counts.get('holds', 0)} of {sum(counts.values()) if counts else 20} of the paper's orderings hold")
        if counts.get("reversed"):
            text += f" ({counts['reversed']} reversed)"
        if drift:
            text += (f"; {100 * drift['in_wedge_mean']:.0f} % of the eigenvalues are still in their wedge "
                     f"(median move {drift['moved_median']:.3f}), and the paper's \"do not significantly deviate\" "
                     f"is {drift['verdict']}")
        parts.append(text + ".")
    if contrast:
        parts.append(f"The ring decides {'more' if contrast['ratio_prior'] > contrast['ratio_learn'] else 'less'} "
                     f"when the eigenvalues stay near it: worst over best cell {contrast['ratio_prior']:.1f}x in the "
                     f"prior regime against {contrast['ratio_learn']:.1f}x in the learn regime (permutation test paired "
                     f"over seeds, p = {contrast['p']:.2g}: {contrast['verdict']}).")
        if contrast["verdict"] == "holds":
            parts.append("So the prior is the model's memory while the eigenvalues stay on their ring, and "
                         "training repairs a poor ring once they may learn.")
    return " ".join(parts)


def ordering_counts(claim_rows: list[dict]) -> dict:
    """How many of a sweep's claims hold, are not significant, are reversed or were not tested."""
    out = {v: 0 for v in (*claims.VERDICTS, "not tested")}
    for r in claim_rows:
        out[r["result"]["verdict"] if r["result"] else "not tested"] += 1
    return out


# --------------------------------------------------------------------------- the two sweeps

def paper_table2() -> dict:
    """The paper's Table II: ``{"phases_pi", "rings", "mean", "std"}`` (``(3, 4)`` lists)."""
    return {"phases_pi": list(PHASES_PI), "rings": [list(r) for r in RINGS],
            "mean": [[c[0] for c in PAPER_TABLE2[p]] for p in PHASES_PI],
            "std": [[c[1] for c in PAPER_TABLE2[p]] for p in PHASES_PI]}


def paper_fig9() -> dict:
    """The paper's Fig. 9: ``{"0.1": {"mean", "var"}, "0": {...}}``."""
    return {f"{q:g}": dict(v) for q, v in PAPER_FIG9.items()}


def table2_summary(models: list[dict]) -> dict:
    """The grid, its drift, the orderings and the paper's claims tested."""
    grid = table2_grid(models)
    rows = table2_claims(models)
    return {"grid": grid, "drift_grid": drift_grid(models), "orderings": table2_orderings(grid), "claims": rows,
            "claim_counts": ordering_counts(rows)}


def smooth_q_summary_all(models: list[dict]) -> dict:
    """The Q distributions, the orderings and the paper's claims tested."""
    summary = smooth_q_summary(models)
    rows = smooth_q_claims(models)
    return {"q": summary, "orderings": smooth_q_orderings(summary, models), "claims": rows,
            "claim_counts": ordering_counts(rows)}


def _table2_lines(res: dict) -> list[str]:
    g, p = res["grid"], res["paper"]
    head = ["phase"] + [f"[{lo:g}, {hi:g}]" for lo, hi in RINGS]
    rows = [head]
    for i, ph in enumerate(PHASES_PI):
        cells = []
        for j in range(len(RINGS)):
            m, s = g["mean"][i][j], g["std"][i][j]
            ours = "-" if m is None else f"{m:.2f}" + ("" if s is None else f"±{s:.2f}")
            beat = g.get("beat", [[None] * 4] * 3)[i][j]
            conv = "" if beat is None else f" {beat}/{g['n'][i][j]}"
            wedge = res.get("drift_grid", {}).get("in_wedge", [[None] * 4] * 3)[i][j]
            drift = "" if wedge is None else f" w{100 * wedge:.0f}%"
            cells.append(f"{ours}{conv}{drift} (paper {p['mean'][i][j]:.2f}±{p['std'][i][j]:.2f})")
        rows.append([f"{ph:g}π"] + cells)
    widths = [max(len(r[k]) for r in rows) for k in range(len(head))]
    return (["test RMSE (K), mean ± std over seeds, models beating persistence / models, share of eigenvalues "
             "in the wedge (w):"] + ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows])


def _smooth_q_lines(res: dict) -> list[str]:
    lines = ["test MSE (K^2) over seeds:"]
    for key, v in res["q"].items():
        pap = res["paper"].get(key, {})
        var = "-" if v["var"] is None else f"{v['var']:.4f}"
        mean = "-" if v["mean"] is None else f"{v['mean']:.3f}"
        lines.append(f"  Q = {key}: mean {mean}, var {var} over {len(v['mse_K2'])} models "
                     f"(paper mean {pap.get('mean')}, var {pap.get('var')}); "
                     f"MSEs {', '.join(f'{x:.3f}' for x in v['mse_K2'])}")
    return lines


@dataclass(frozen=True)
class SweepKind:
    """One of the paper's experiments: what it varies, its default seeds and chunk, and how it is read."""
    name: str
    varied: tuple                                   # Config fields the sweep sets itself
    seeds: int                                      # default number of seeds
    chunk: int                                      # default models trained together
    configs: Callable                               # (base, seeds) -> [(config, labels)]
    summarise: Callable                             # models -> the summary fields of results.json
    paper: Callable                                 # () -> the paper's numbers
    lines: Callable                                 # results -> the table's lines of format_summary


# Chunks: at batch 16 a step of 24 models cost what one of 12 did on 2 cores (`complexndm bench
# --multi 12 24 60`); 32 models (Table II's 96 in 3 chunks) and Fig. 9's 8 seed pairs a step.
TABLE2 = SweepKind("table2", ("seed", "r_min", "r_max", "max_phase"), 8, 32, table2_configs,
                   table2_summary, paper_table2, _table2_lines)
SMOOTH_Q = SweepKind("smooth-q", ("seed", "smooth_q"), 16, 16, smooth_q_configs,
                     smooth_q_summary_all, paper_fig9, _smooth_q_lines)
KINDS = {k.name: k for k in (TABLE2, SMOOTH_Q)}
SWEEPS = tuple(KINDS)
DEFAULT_SEEDS = {k.name: k.seeds for k in KINDS.values()}
DEFAULT_CHUNKS = {k.name: k.chunk for k in KINDS.values()}


def sweep_kind(name: str) -> SweepKind:
    """The :class:`SweepKind` called ``name``; ``ValueError`` naming the choices otherwise."""
    if name not in KINDS:
        raise ValueError(f"sweep must be one of {', '.join(KINDS)} (got {name!r})")
    return KINDS[name]


def sweep_configs(name: str, base: Config, seeds) -> list[tuple[Config, dict]]:
    """Every ``(config, labels)`` of sweep ``name`` over ``seeds``."""
    return sweep_kind(name).configs(base, seeds)


def paper_reference(kind: str) -> dict:
    """The paper's numbers of a sweep (:func:`paper_table2`, :func:`paper_fig9`)."""
    return sweep_kind(kind).paper()


def summarise(kind: str, models: list[dict]) -> dict:
    """The kind's summary, the drift claim, the convergence and the paper's numbers."""
    k = sweep_kind(kind)
    return {**k.summarise(models), "drift": drift_claim(models), "convergence": convergence(models),
            "paper": k.paper()}


# --------------------------------------------------------------------------- running

def thin_curve(values, n_points: int = LOSS_POINTS) -> dict:
    """``{"step", "loss"}``: a per-step series ``(n,)`` as the means of at most ``n_points`` consecutive
    runs of steps, each at its runs' mean step (steps count from 1)."""
    v = np.asarray(values, np.float64)
    if v.size == 0:
        return {"step": [], "loss": []}
    parts = np.array_split(np.arange(1, v.size + 1), min(n_points, v.size))
    return {"step": [float(p.mean()) for p in parts], "loss": [float(v[p - 1].mean()) for p in parts]}


def model_record(labels: dict, summary: dict, losses, persistence_rmse_K: float, linear_rmse_K: float | None = None,
                 eigen: dict | None = None) -> dict:
    """One model's row of ``results.json``: its labels, ``ModelResult.summary()``, its loss curve
    (:func:`thin_curve`), its test RMSE against the baselines on the same windows
    (``persistence_ratio = RMSE / RMSE_persistence``, ``skill = 1 - persistence_ratio``, ``linear_ratio
    = RMSE / RMSE_linear``) and, with ``eigen = {"init", "learned"}`` (:func:`eigen_params`), the
    eigenvalue parameters and their :func:`ring_drift` from the model's own ring."""
    ratio = summary["test_rmse_K"] / persistence_rmse_K
    rec = {**labels, **{k: v for k, v in summary.items() if k not in labels}, "loss_curve": thin_curve(losses),
           "persistence_rmse_K": persistence_rmse_K, "persistence_ratio": ratio, "skill": 1.0 - ratio}
    if linear_rmse_K is not None:
        rec.update(linear_rmse_K=linear_rmse_K, linear_ratio=summary["test_rmse_K"] / linear_rmse_K)
    if eigen is not None:
        rec.update(eigen=eigen, drift=ring_drift(eigen["init"], eigen["learned"], summary["r_min"], summary["r_max"],
                                                 summary["max_phase"]))
    return rec


def model_name(labels: dict) -> str:
    """A model's run-folder name from its labels, e.g. ``prior-s0-p0.1-r0.9-1-q0.1``."""
    return (f"{labels['regime']}-" if labels.get("regime") else "") + (
        f"s{labels['seed']}-p{labels.get('phase_pi', 0):g}-r{labels.get('r_min', 0):g}-{labels.get('r_max', 1):g}"
        f"-q{labels.get('smooth_q', 0.1):g}")


def write_model_run(folder, config: Config, result, record: dict, res: dict, chunk: dict, dataset, linear) -> None:
    """One model of a sweep as a run folder that the run pages and Compare read like any run, in the
    trainer's format (``train.train``): ``config.json``, ``data.json``, ``init.npz``, ``best.npz``,
    ``last.npz``, ``linear.npz``, ``metrics.jsonl`` (every good step's loss, every epoch's validation),
    ``summary.json`` (the trainer's fields, the baselines on the same windows, ``skill``,
    ``persistence_ratio``, ``linear_ratio`` and the drift) and ``status.json``. Atomic writes."""
    run = runs.Run(folder)
    run.path.mkdir(parents=True, exist_ok=True)
    runs.write_json(run.file("config.json"), config.to_dict())
    runs.write_json(run.file("data.json"), {**res["data"], "scales": dataset.scales})
    runs.save_params(run.file("init.npz"), init_params(jax.random.key(config.seed), config))
    runs.save_params(run.file("best.npz"), result.best_params)
    runs.save_params(run.file("last.npz"), result.params)
    baselines.save_linear(run.file(baselines.LINEAR_FILE), linear)
    per_epoch = max(1, chunk["steps"] // config.epochs)         # epoch_plan: every epoch has the same steps
    lines = [{"kind": "step", "step": i + 1, "epoch": i // per_epoch + 1, "loss": loss}
             for i, loss in enumerate(result.losses)]
    lines += [{"kind": "epoch", **h} for h in result.history]
    runs.atomic_write_bytes(run.file("metrics.jsonl"), "".join(json.dumps(x) + "\n" for x in lines).encode())
    steps = chunk["steps"]
    summary = {**result.test, "n_params": chunk["n_params"], "device": res["device"]["name"],
               "platform": res["device"]["platform"], "mode": chunk["mode"], "wall_s": chunk["wall_s"],
               "compile_s": chunk["compile_s"], "train_s": chunk["train_s"], "steps": steps,
               "epochs_done": len(result.history), "step_ms": 1000 * chunk["train_s"] / max(steps, 1),
               "best_val_rmse_K": record.get("best_val_rmse_K"), "stopped": False, "baselines": res["baselines"],
               "skill": record["skill"], "persistence_ratio": record["persistence_ratio"],
               "linear_ratio": record.get("linear_ratio"), "drift": record.get("drift"),
               "chunk_models": chunk["models"], "failed_step": result.failed_step}
    runs.write_json(run.file("summary.json"), summary)
    runs.write_json(run.file("status.json"), {"state": "finished" if result.failed_step is None else "failed",
                                              "message": "trained in a sweep", "step": steps,
                                              "total_steps": steps, "time": time.time()})


class _ChunkInfo(Callback):
    """What a chunk's training loop reports: its mode, compile time and parameters, then its steps."""

    def __init__(self):
        self.info, self.end = {}, {}

    def on_phase(self, phase: str, info: dict) -> None:
        self.info = dict(info)

    def on_end(self, summary: dict) -> None:
        self.end = dict(summary)


def model_eigen(config: Config, learned) -> dict:
    """``{"init", "learned"}`` eigenvalue parameters of a model trained from ``jax.random.key(config.seed)``
    (as ``train_many`` draws it) and ending at the parameters ``learned``."""
    return {"init": eigen_params(init_params(jax.random.key(config.seed), config)), "learned": eigen_params(learned)}


def run_sweep(name: str, base: Config, seeds, info: dict, *, out, chunk: int | None = None,
              order: str = "per_model", progress: bool = True, frame=None, budget: str = "custom",
              regime: str | None = None, dataset=None, should_stop=None, items=None, callbacks=(),
              on_chunk=None, run_root=None, part_of: str | None = None) -> dict:
    """Train every model of sweep ``name`` in chunks of ``chunk`` models trained together (default:
    the kind's) and write ``out``.

    ``info`` is :func:`experiment.data_info_for`'s record (``frame``/``dataset`` skip rebuilding the
    data). ``items`` replaces the kind's ``(config, labels)`` list (a grid's chosen cells);
    ``callbacks`` go to every chunk's training; ``on_chunk(part, results, res)`` is called after each
    finished chunk, before ``results.json`` is rewritten; with ``run_root`` every finished model is
    also a run folder ``run_root/<name>`` (:func:`write_model_run`; ``name`` from its labels or
    :func:`model_name`). ``part_of`` marks the sweep as a part of a larger job (a grid of the app),
    which :func:`find_results` then leaves out. ``should_stop() -> bool``, polled before
    every step, ends the sweep: the chunk in progress is dropped, the finished chunks are kept and
    ``status.json`` reads ``stopped``. Returns the results object that ``out/results.json`` holds.
    """
    kind = sweep_kind(name)
    chunk = kind.chunk if chunk is None else chunk
    if not (isinstance(chunk, int) and chunk >= 1):
        raise ValueError(f"--chunk must be a positive integer (got {chunk!r})")
    items = kind.configs(base, seeds) if items is None else list(items)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    dataset = prepare_data(base, info, frame=frame) if dataset is None else dataset
    dev = device_info()
    base_metrics, linear = baselines.baseline_metrics(dataset.train, dataset.test, base.prediction_length,
                                                 base.estimation_length)
    steps = epoch_plan(len(dataset.train.starts), base.batch_size, base.epochs)[2]
    res = {"schema": SCHEMA, "kind": name, "budget": budget, "regime": regime, "config": base.to_dict(),
           "seeds": sorted({lab["seed"] for _, lab in items}),
           "data": {**info, "n_train_windows": int(dataset.train.num_windows),
                    "n_val_windows": int(dataset.val.num_windows), "n_test_windows": int(dataset.test.num_windows)},
           "device": dev, "order": order, "chunk": chunk, "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
           "n_models": len(items), "models": [], "chunks": [], "spread": "sample std / variance (ddof=1)",
           "baselines": base_metrics, "steps_per_model": steps, "part_of": part_of}
    pers, lin = base_metrics["persistence"]["test_rmse_K"], base_metrics["linear"]["test_rmse_K"]

    def write(state: str, message: str = ""):
        res.update(summarise(name, res["models"]) if res["models"] else {})
        res["wall_s"] = time.perf_counter() - t0
        runs.write_json(out / "results.json", res)
        runs.write_json(out / "status.json", {"state": state, "message": message, "done": len(res["models"]),
                                              "total": len(items), "time": time.time()})

    write("running", "starting")
    n_chunks = math.ceil(len(items) / chunk)
    for c in range(n_chunks):
        part = items[c * chunk:(c + 1) * chunk]
        tc = time.perf_counter()
        seen = _ChunkInfo()
        results = multi.train_many([cfg for cfg, _ in part], dataset, order=order, progress=progress,
                                   desc=f"{name} {c + 1}/{n_chunks}",
                                   callbacks=[seen, *callbacks, *([_StopWhen(should_stop)] if should_stop else ())])
        if should_stop and should_stop():
            write("stopped", f"stopped by the user; {len(res['models'])} of {len(items)} models finished "
                             f"(the chunk in progress was dropped)")
            return res
        for (cfg, labels), r in zip(part, results):
            res["models"].append(model_record(labels, r.summary(), r.losses, pers, lin,
                                              model_eigen(cfg, r.best_params)))
        wall = time.perf_counter() - tc
        info = {"models": len(part), "wall_s": wall, "s_per_step": wall / steps, "steps": steps,
                "mode": seen.info.get("mode"), "compile_s": seen.info.get("compile_s"),
                "train_s": seen.end.get("train_s", wall), "n_params": seen.info.get("n_params")}
        res["chunks"].append(info)
        if run_root is not None:
            for (cfg, labels), r, rec in zip(part, results, res["models"][-len(part):]):
                write_model_run(Path(run_root) / labels.get("name", model_name(labels)), cfg, r, rec, res, info,
                                dataset, linear)
        if on_chunk is not None:
            on_chunk(part, results, res)
        write("running" if c + 1 < n_chunks else "finished", f"{len(res['models'])} of {len(items)} models")
    return res


class _StopWhen(Callback):
    """Ends a chunk's training at the next step once ``should_stop()`` is true."""

    def __init__(self, should_stop):
        self._should_stop = should_stop

    def should_stop(self) -> bool:
        return bool(self._should_stop())


def format_summary(res: dict) -> str:
    """Plain-text table of a sweep's results with the paper's numbers, the baselines, the drift, the
    claims tested and the orderings."""
    lines = list(sweep_kind(res["kind"]).lines(res))
    conv, base = res.get("convergence"), res.get("baselines", {})
    if conv and "persistence" in base:
        lin = base.get("linear")
        lines.append(f"beat persistence ({base['persistence']['test_rmse_K']:.3f} K on the same test windows"
                     + (f"; the linear baseline {lin['test_rmse_K']:.3f} K" if lin else "") +
                     f"): {conv['beat']} of {conv['n']} models")
        for f in conv["failed"]:
            lines.append("  not converged: " + ", ".join(f"{k} {f[k]:g}" for k in LABELS if f.get(k) is not None)
                         + f": {f['test_rmse_K']:.3f} K ({f['persistence_ratio']:.2f}x persistence)")
    d = res.get("drift")
    if d:
        lines.append(f"drift from the ring: {100 * d['in_wedge_mean']:.0f} % of eigenvalues still in the wedge "
                     f"(fewest in a model {100 * d['in_wedge_min']:.0f} %), median |Δλ| {d['moved_median']:.3g}, "
                     f"largest {d['moved_max']:.3g}, median phase drift {d['phase_drift_median']:.3g} rad; "
                     f"'the eigenvalues do not significantly deviate': {d['verdict']} "
                     f"(KS, Fisher over {d['n_models']} models: p {d['p_r2']:.2g} for |λ|², {d['p_phase']:.2g} for the phase)")
    if res.get("claims"):
        counts = res.get("claim_counts") or ordering_counts(res["claims"])
        lines.append(f"the paper's claims ({counts['holds']} hold, {counts['not significant']} not significant, "
                     f"{counts['reversed']} reversed; one-sided at 5 %, effect: Hodges-Lehmann shift with the "
                     f"test's own 90 % interval; p_BH: Benjamini-Hochberg over the list):")
        for c in res["claims"]:
            lines.append(f"  {c['claim']}: {c['reading']}{claim_interval(c['result'])}, p_BH {_p_or_dash(c['p_bh'])}")
    lines.append("orderings: " + ", ".join(f"{k}={v}" for k, v in res.get("orderings", {}).items()))
    steps = [ch["s_per_step"] for ch in res.get("chunks", []) if "s_per_step" in ch]
    per_step = f", {1e3 * float(np.median(steps)):.0f} ms a step (median over chunks of {res['chunk']})" if steps else ""
    lines.append(f"{res['n_models']} models, wall {res.get('wall_s', 0):.0f} s{per_step}")
    return "\n".join(lines)


def _p_or_dash(p) -> str:
    return "-" if p is None else f"{p:.2g}"


def claim_interval(r: dict | None) -> str:
    """``"  [test, effect +0.123 (90 % interval +0.01 to +0.25)]"``, or ``""`` for an untested claim."""
    if not r:
        return ""
    end = lambda v, sign: ("-inf" if sign < 0 else "+inf") if v is None else f"{v:+.3g}"
    return (f"  [{r['test']}, {r.get('effect_name', 'effect')} {r['effect']:+.3g} "
            f"({100 * r['ci_level']:.0f} % interval {end(r['ci'][0], -1)} to {end(r['ci'][1], 1)})]")


def find_results(roots, kind: str) -> list[Path]:
    """``results.json`` files of sweep ``kind`` under ``roots`` (recursively), newest first; a sweep
    that is a part of a larger job (``part_of``) is left out."""
    found = []
    for root in roots:
        root = Path(root)
        if not root.is_dir():
            continue
        for p in root.rglob("results.json"):
            try:
                res = json.loads(p.read_text())
                if res.get("kind") == kind and not res.get("part_of"):
                    found.append(p)
            except (OSError, ValueError):
                continue
    return sorted(found, key=lambda p: p.stat().st_mtime, reverse=True)


def newest_by_regime(roots, kind: str) -> dict:
    """``{regime: (path, results)}``: the newest sweep of ``kind`` with a finished model in each regime
    (:data:`REGIMES` order) under ``roots``; a regime without one is absent."""
    out = {}
    for p in find_results(roots, kind):
        try:
            res = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        regime = res.get("regime")
        if regime in REGIMES and regime not in out and res.get("models"):
            out[regime] = (p, res)
    return {r: out[r] for r in REGIMES if r in out}
