"""The paper's experiments, each as many models trained together (:func:`multi.train_many`).

* ``table2``: Table II, the initial eigenvalue ring: max phase ``Phi`` in (0.1 pi, 0.5 pi, pi) by
  magnitude range ``[r_min, r_max]`` in ([0, 0.5], [0, 1], [0.5, 1], [0.9, 1]), test RMSE (K) mean
  and standard deviation over seeds.
* ``smooth-q``: Fig. 9, the smoothness ablation: ``Q = 0`` against ``Q = 0.1`` over seeds, the test
  MSE (K^2) of each model, their mean and variance, and Gaussian KDE curves (Scott's bandwidth).

Spread is the sample standard deviation / variance (``ddof = 1``); the paper does not say which it used.

Budgets (:data:`BUDGETS`): ``default`` is the learn recipe's plan for the bench, the CLI's default
run (:mod:`recipe`): 5 epochs of all ~9,600 training windows at batch 16, peak learning rate 1e-2,
the scaled start of fu, the eigenvalues at 10x the rate, the first 2 epochs on each window's first
8 steps (3,005 steps a model). On a 2-core CPU Table II's 60 models (5 seeds, 2 chunks of 30) took
3.2 min and Fig. 9's 32 (16 seed pairs, 2 chunks of 16) 2.8 min, and every model beat persistence.
The budget before it (4 epochs, eigenvalue rate 1x, no short epochs) left 37 of Table II's 60
models on the plateau of an estimate that ignores the initial state (about 1.2x persistence):
every ``r_max = 0.5`` model and most at a phase bound of 0.5 pi or pi (``recipe`` says why, with
the measurements). Under the default the eigenvalues leave their initial ring, so the ring decides
far less than in the paper's Table II: the paper's chosen cell is still the best, but most of
its orderings are no longer significant. ``complexndm sweep table2 --eigen-lr-scale 1
--short-epochs 0`` shows the ring's effect with eigenvalues that stay near their start (and
models that do not all converge). :func:`convergence` names every model that does not beat
persistence, and its loss curve is kept.
``paper`` is the paper's (300 epochs, batch 1024, 200k windows, peak lr 2e-4), for a GPU; ``tiny``
is for tests. Every other setting is the paper's ``Config()``; the recurrence mode is ``auto``.

Seeds (:data:`DEFAULT_SEEDS`): 5 for Table II (the smallest one-sided Mann-Whitney p of 5 against 5
is 1/252) and 16 for Fig. 9, paired: a seed's ``Q = 0`` and ``Q = 0.1`` models have the same
initialisation and batch order (``multi.train_many`` draws both from the model's ``seed``).

A sweep writes its run folder: ``results.json`` (kind, budget, base config, data record, device,
every model's per-model fields, Table III test metrics, validation and loss curves and its ratio to
persistence on the same test windows, the grid or the Q distributions, the paper's numbers, the
orderings, the paper's claims tested (:mod:`claims`), the convergence, wall and step times), rewritten after each chunk
of models so a long sweep can be watched, and ``status.json``.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from complexndm_core import claims, multi, recipe, runs
from complexndm_core.baselines import persistence_metrics
from complexndm_core.config import Config
from complexndm_core.experiment import prepare_data
from complexndm_core.sharding import device_info
from complexndm_core.step import epoch_plan
from complexndm_core.train import Callback

SWEEPS = ("table2", "smooth-q")
PHASES_PI = (0.1, 0.5, 1.0)                                   # Table II rows: max phase / pi
RINGS = ((0.0, 0.5), (0.0, 1.0), (0.5, 1.0), (0.9, 1.0))      # Table II columns: [r_min, r_max]
QS = (0.0, 0.1)                                               # Fig. 9: smoothness weights compared
SCHEMA = 1

# Paper Table II: test RMSE (K), mean and std over seeds; rows PHASES_PI, columns RINGS.
PAPER_TABLE2 = {
    0.1: ((5.69, 0.21), (1.77, 0.21), (1.28, 0.13), (1.03, 0.04)),
    0.5: ((6.16, 0.49), (3.89, 1.30), (3.68, 1.43), (2.37, 0.95)),
    1.0: ((6.79, 1.07), (4.82, 1.63), (4.31, 1.69), (3.25, 1.48)),
}
# Paper Fig. 9 / section IV-C: test MSE (K^2) over 6 seeds.
PAPER_FIG9 = {0.1: {"mean": 1.07, "var": 0.0064}, 0.0: {"mean": 1.18, "var": 0.0081}}
DEFAULT_SEEDS = {"table2": 5, "smooth-q": 16}   # enough seeds to decide a one-sided test at 5 %

# Config overrides of each budget (on top of Config(), the paper's Table IV). "default" is the learn
# recipe's plan for the bench with no flags set (recipe.plan): 3,005 steps.
BUDGETS = {
    "default": {"epochs": recipe.LEARN_EPOCHS, "batch_size": recipe.MIN_BATCH, "num_samples": 0,
                "peak_lr": recipe.learn_lr(recipe.MIN_BATCH), "scale_fu_init": True,
                "eigen_lr_scale": recipe.EIGEN_LR_SCALE, "short_epochs": recipe.learn_short_epochs(recipe.LEARN_EPOCHS),
                "short_length": recipe.SHORT_LENGTH},
    "paper": {"epochs": 300, "batch_size": 1024, "num_samples": 200_000, "peak_lr": 2e-4},
    "tiny": {"epochs": 1, "batch_size": 16, "num_samples": 48, "estimation_length": 16, "hidden_size": 8,
             "n_state": 8, "peak_lr": 3e-3, "mode": "serial"},      # serial: compiles fastest at this size
}
# models per step, per sweep: 30 (2.5 seeds) of Table II, 8 seeds' Q pairs. At batch 16 a step of 24
# models cost what one of 12 did on 2 cores (88 ms, `complexndm bench --multi 12 24 60`).
DEFAULT_CHUNKS = {"table2": 30, "smooth-q": 16}
LOSS_POINTS = 200    # points of each model's stored loss curve


# --------------------------------------------------------------------------- configs

def budget_config(budget: str = "default", **changes) -> Config:
    """``Config()`` with a budget's overrides, then ``changes`` (explicit flags win)."""
    if budget not in BUDGETS:
        raise ValueError(f"budget must be one of {', '.join(BUDGETS)} (got {budget!r})")
    return Config().replace(**{**BUDGETS[budget], **changes})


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


def sweep_configs(name: str, base: Config, seeds) -> list[tuple[Config, dict]]:
    if name == "table2":
        return table2_configs(base, seeds)
    if name == "smooth-q":
        return smooth_q_configs(base, seeds)
    raise ValueError(f"sweep must be one of {', '.join(SWEEPS)} (got {name!r})")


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


def paper_reference(kind: str) -> dict:
    """The paper's numbers of a sweep: Table II ``{"phases_pi", "rings", "mean", "std"}`` or Fig. 9
    ``{"0.1": {"mean", "var"}, "0": {...}}``."""
    if kind == "table2":
        return {"phases_pi": list(PHASES_PI), "rings": [list(r) for r in RINGS],
                "mean": [[c[0] for c in PAPER_TABLE2[p]] for p in PHASES_PI],
                "std": [[c[1] for c in PAPER_TABLE2[p]] for p in PHASES_PI]}
    if kind == "smooth-q":
        return {f"{q:g}": dict(v) for q, v in PAPER_FIG9.items()}
    raise ValueError(f"sweep must be one of {', '.join(SWEEPS)} (got {kind!r})")


def summarise(kind: str, models: list[dict]) -> dict:
    """The grid (table2) or the Q distributions (smooth-q), the paper's numbers, the orderings, the
    paper's claims tested (:func:`table2_claims`, :func:`smooth_q_claims`) and the convergence."""
    if kind == "table2":
        grid = table2_grid(models)
        return {"grid": grid, "orderings": table2_orderings(grid), "claims": table2_claims(models),
                "convergence": convergence(models), "paper": paper_reference(kind)}
    summary = smooth_q_summary(models)
    return {"q": summary, "orderings": smooth_q_orderings(summary, models), "claims": smooth_q_claims(models),
            "convergence": convergence(models), "paper": paper_reference(kind)}


# --------------------------------------------------------------------------- running

def thin_curve(values, n_points: int = LOSS_POINTS) -> dict:
    """``{"step", "loss"}``: a per-step series ``(n,)`` as the means of at most ``n_points`` consecutive
    runs of steps, each at its runs' mean step (steps count from 1)."""
    v = np.asarray(values, np.float64)
    if v.size == 0:
        return {"step": [], "loss": []}
    parts = np.array_split(np.arange(1, v.size + 1), min(n_points, v.size))
    return {"step": [float(p.mean()) for p in parts], "loss": [float(v[p - 1].mean()) for p in parts]}


def model_record(labels: dict, summary: dict, losses, persistence_rmse_K: float) -> dict:
    """One model's row of ``results.json``: its labels, ``ModelResult.summary()``, its loss curve
    (:func:`thin_curve`) and its test RMSE against persistence on the same windows:
    ``persistence_ratio = RMSE / RMSE_persistence`` and ``skill = 1 - persistence_ratio``."""
    ratio = summary["test_rmse_K"] / persistence_rmse_K
    return {**labels, **{k: v for k, v in summary.items() if k not in labels}, "loss_curve": thin_curve(losses),
            "persistence_rmse_K": persistence_rmse_K, "persistence_ratio": ratio, "skill": 1.0 - ratio}


def run_sweep(name: str, base: Config, seeds, info: dict, *, out, chunk: int | None = None,
              order: str = "per_model", progress: bool = True, frame=None, budget: str = "custom",
              dataset=None, should_stop=None) -> dict:
    """Train every model of sweep ``name`` in chunks of ``chunk`` models trained together (default
    :data:`DEFAULT_CHUNKS`) and write ``out``.

    ``info`` is :func:`experiment.data_info_for`'s record (``frame``/``dataset`` skip rebuilding the
    data). ``should_stop() -> bool``, polled before every step, ends the sweep: the chunk in progress
    is dropped, the finished chunks are kept and ``status.json`` reads ``stopped``. Returns the results
    object that ``out/results.json`` holds.
    """
    chunk = DEFAULT_CHUNKS.get(name) if chunk is None else chunk
    if not (isinstance(chunk, int) and chunk >= 1):
        raise ValueError(f"--chunk must be a positive integer (got {chunk!r})")
    items = sweep_configs(name, base, seeds)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    dataset = prepare_data(base, info, frame=frame) if dataset is None else dataset
    dev = device_info()
    persistence = persistence_metrics(dataset.test, base.prediction_length, base.estimation_length)
    steps = epoch_plan(len(dataset.train.starts), base.batch_size, base.epochs)[2]
    res = {"schema": SCHEMA, "kind": name, "budget": budget, "config": base.to_dict(), "seeds": _seeds(seeds),
           "data": {**info, "n_train_windows": int(dataset.train.num_windows),
                    "n_val_windows": int(dataset.val.num_windows), "n_test_windows": int(dataset.test.num_windows)},
           "device": dev, "order": order, "chunk": chunk, "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
           "n_models": len(items), "models": [], "chunks": [], "spread": "sample std / variance (ddof=1)",
           "baselines": {"persistence": persistence}, "steps_per_model": steps}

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
        results = multi.train_many([cfg for cfg, _ in part], dataset, order=order, progress=progress,
                                   desc=f"{name} {c + 1}/{n_chunks}",
                                   callbacks=[_StopWhen(should_stop)] if should_stop else ())
        if should_stop and should_stop():
            write("stopped", f"stopped by the user; {len(res['models'])} of {len(items)} models finished "
                             f"(the chunk in progress was dropped)")
            return res
        for (cfg, labels), r in zip(part, results):
            res["models"].append(model_record(labels, r.summary(), r.losses, persistence["test_rmse_K"]))
        wall = time.perf_counter() - tc
        res["chunks"].append({"models": len(part), "wall_s": wall, "s_per_step": wall / steps})
        write("running" if c + 1 < n_chunks else "finished", f"{len(res['models'])} of {len(items)} models")
    return res


class _StopWhen(Callback):
    """Ends a chunk's training at the next step once ``should_stop()`` is true."""

    def __init__(self, should_stop):
        self._should_stop = should_stop

    def should_stop(self) -> bool:
        return bool(self._should_stop())


def format_summary(res: dict) -> str:
    """Plain-text table of a sweep's results with the paper's numbers, and the orderings."""
    lines = []
    if res["kind"] == "table2":
        g, p = res["grid"], res["paper"]
        head = ["phase"] + [f"[{lo:g}, {hi:g}]" for lo, hi in RINGS]
        rows = [head]
        for i, ph in enumerate(PHASES_PI):
            cells = []
            for j in range(len(RINGS)):
                m, s = g["mean"][i][j], g["std"][i][j]
                ours = "-" if m is None else f"{m:.2f}" + ("" if s is None else f"±{s:.2f}")
                cells.append(f"{ours} (paper {p['mean'][i][j]:.2f}±{p['std'][i][j]:.2f})")
            rows.append([f"{ph:g}π"] + cells)
        widths = [max(len(r[k]) for r in rows) for k in range(len(head))]
        lines += ["test RMSE (K), mean ± std over seeds:"]
        lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    else:
        lines.append("test MSE (K^2) over seeds:")
        for key, v in res["q"].items():
            pap = res["paper"].get(key, {})
            var = "-" if v["var"] is None else f"{v['var']:.4f}"
            mean = "-" if v["mean"] is None else f"{v['mean']:.3f}"
            lines.append(f"  Q = {key}: mean {mean}, var {var} over {len(v['mse_K2'])} models "
                         f"(paper mean {pap.get('mean')}, var {pap.get('var')}); "
                         f"MSEs {', '.join(f'{x:.3f}' for x in v['mse_K2'])}")
    conv, pers = res.get("convergence"), res.get("baselines", {}).get("persistence")
    if conv and pers:
        lines.append(f"beat persistence ({pers['test_rmse_K']:.3f} K on the same test windows): "
                     f"{conv['beat']} of {conv['n']} models")
        for f in conv["failed"]:
            lines.append("  not converged: " + ", ".join(f"{k} {f[k]:g}" for k in LABELS if f.get(k) is not None)
                         + f": {f['test_rmse_K']:.3f} K ({f['persistence_ratio']:.2f}x persistence)")
    if res.get("claims"):
        lines.append("the paper's claims (one-sided tests at 5 %; p_BH: Benjamini-Hochberg over the list):")
        for c in res["claims"]:
            r = c["result"]
            extra = "" if not r else (f"  [{r['test']}, effect {r['effect']:+.3f} "
                                      f"(95 % CI {r['ci95'][0]:+.3f} to {r['ci95'][1]:+.3f}), p_BH {c['p_bh']:.2g}]")
            lines.append(f"  {c['claim']}: {c['reading']}{extra}")
    lines.append("orderings: " + ", ".join(f"{k}={v}" for k, v in res.get("orderings", {}).items()))
    steps = [ch["s_per_step"] for ch in res.get("chunks", []) if "s_per_step" in ch]
    per_step = f", {1e3 * float(np.median(steps)):.0f} ms a step (median over chunks of {res['chunk']})" if steps else ""
    lines.append(f"{res['n_models']} models, wall {res.get('wall_s', 0):.0f} s{per_step}")
    return "\n".join(lines)


def find_results(roots, kind: str) -> list[Path]:
    """``results.json`` files of sweep ``kind`` under ``roots`` (recursively), newest first."""
    import json

    found = []
    for root in roots:
        root = Path(root)
        if not root.is_dir():
            continue
        for p in root.rglob("results.json"):
            try:
                if json.loads(p.read_text()).get("kind") == kind:
                    found.append(p)
            except (OSError, ValueError):
                continue
    return sorted(found, key=lambda p: p.stat().st_mtime, reverse=True)
