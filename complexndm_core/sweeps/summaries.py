"""A sweep's models read as the paper reads them: Table II's grid (mean and sample std over seeds,
``ddof = 1``: the paper does not say which it used), Fig. 9's test-MSE distributions and their KDE,
the orderings, the paper's claims put to tests over seeds (:mod:`claims`), and which models beat
persistence."""
from __future__ import annotations

import math

import numpy as np

from complexndm_core.sweeps import claims
from complexndm_core.sweeps.drift import drift_grid
from complexndm_core.sweeps.paper import PHASE_CLAIMS, PHASES_PI, RING_CLAIMS, RINGS, ring_label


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


def cell_by_seed(models: list[dict], phase_pi: float, ring, key: str = "test_rmse_K") -> dict[int, float]:
    """``{seed: key}`` of every finished model of one Table II cell."""
    return {m["seed"]: m[key] for m in models if m.get("failed_step") is None and m["phase_pi"] == phase_pi
            and (m["r_min"], m["r_max"]) == tuple(ring)}


def _cell_claim(claim: str, family: str, better: tuple, worse: tuple, models: list[dict]) -> dict:
    """One claim that the Table II cell ``better = (phase_pi, ring)`` beats the cell ``worse``.

    A seed's models in every cell share their initialisation draws, MLP weights and batch order
    (:func:`table2_configs` gives them all the seed's ``seed``; only the ring and the phase bound
    differ), so two cells are compared **paired by seed**: the one-sided Wilcoxon signed-rank test on
    the seeds both cells finished (:func:`claims.compare_paired`), which takes out what a seed does
    in every cell. Cells with fewer than two seeds in common fall back to the unpaired Mann-Whitney U
    (:func:`claims.compare_independent`), which every row also keeps as ``unpaired``."""
    b, w = cell_by_seed(models, *better), cell_by_seed(models, *worse)
    shared = sorted(set(b) & set(w))
    unpaired = claims.compare_independent(list(b.values()), list(w.values()))
    paired = claims.compare_paired([b[s] for s in shared], [w[s] for s in shared]) if len(shared) >= 2 else None
    return {"claim": claim, "family": family,
            "better": {"phase_pi": better[0], "ring": list(better[1])},
            "worse": {"phase_pi": worse[0], "ring": list(worse[1])},
            "seeds": shared, "result": paired or unpaired, "unpaired": unpaired}


def table2_claims(models: list[dict]) -> list[dict]:
    """Every ordering the paper reads off Table II, tested over seeds on test RMSE, paired by seed
    (:func:`_cell_claim`): per phase, the :data:`RING_CLAIMS`; per ring, the :data:`PHASE_CLAIMS`.
    Rows ``{"claim", "family", "better", "worse", "seeds", "result", "unpaired", "reading", "p_bh"}``."""
    rows = [_cell_claim(f"{ring_label(better)} beats {ring_label(worse)} at Φ = {phase:g}π", "ring",
                        (phase, better), (phase, worse), models)
            for phase in PHASES_PI for better, worse in RING_CLAIMS]
    rows += [_cell_claim(f"Φ = {better:g}π beats Φ = {worse:g}π on {ring_label(ring)}", "phase",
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


def ordering_counts(claim_rows: list[dict]) -> dict:
    """How many of a sweep's claims hold, are not significant, are reversed or were not tested."""
    out = {v: 0 for v in (*claims.VERDICTS, "not tested")}
    for r in claim_rows:
        out[r["result"]["verdict"] if r["result"] else "not tested"] += 1
    return out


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


def table2_lines(res: dict) -> list[str]:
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


def smooth_q_lines(res: dict) -> list[str]:
    lines = ["test MSE (K^2) over seeds:"]
    for key, v in res["q"].items():
        pap = res["paper"].get(key, {})
        var = "-" if v["var"] is None else f"{v['var']:.4f}"
        mean = "-" if v["mean"] is None else f"{v['mean']:.3f}"
        lines.append(f"  Q = {key}: mean {mean}, var {var} over {len(v['mse_K2'])} models "
                     f"(paper mean {pap.get('mean')}, var {pap.get('var')}); "
                     f"MSEs {', '.join(f'{x:.3f}' for x in v['mse_K2'])}")
    return lines
