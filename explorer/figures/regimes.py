"""Table II in both regimes: heatmaps of the test RMSE with each cell's convergence, the drift of the
eigenvalues from their ring, the claims tested, and the paragraph the pair teaches.

Every heatmap has its own colour scale (a bench in the learn regime spans about 1 K, the paper's
table 5 K: on one shared scale one of them is a single colour). Inputs are the summaries of
``complexndm_core.sweeps`` (``table2_grid``, ``drift_grid``, ``drift_claim``, ``regime_contrast``).
"""
from __future__ import annotations

import numpy as np
import pandas as pd
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from complexndm_core.sweeps import PHASES_PI, RINGS

X_LABELS = [f"[{lo:g}, {hi:g}]" for lo, hi in RINGS]
Y_LABELS = [f"Φ = {p:g}π" for p in PHASES_PI]


def _z(rows) -> list:
    return [[np.nan if v is None else v for v in row] for row in rows]


def cell_text(grid: dict, paper: dict | None = None) -> list:
    """Per cell: ``"mean ± std"``, ``"k/n beat persistence"`` from the grid's own counts, and the
    paper's number when ``paper`` is given; ``"–"`` where the cell has no model."""
    out = []
    for i in range(len(PHASES_PI)):
        row = []
        for j in range(len(RINGS)):
            m, s = grid["mean"][i][j], grid["std"][i][j]
            text = "–" if m is None else f"{m:.2f}" + ("" if s is None else f" ± {s:.2f}")
            n, beat = (grid.get("n") or [[None] * 4] * 3)[i][j], (grid.get("beat") or [[None] * 4] * 3)[i][j]
            if m is not None and n and beat is not None:
                text += f"<br>{beat}/{n} beat persistence"
            if paper is not None:
                text += f"<br>paper {paper['mean'][i][j]:.2f}"
            row.append(text)
        out.append(row)
    return out


def _heatmap(fig, z, text, *, col: int, colorbar_x: float, title: str, unit: str, reverse: bool = True,
             zmin=None, zmax=None, colorscale: str = "Viridis") -> None:
    fig.add_trace(go.Heatmap(z=z, x=X_LABELS, y=Y_LABELS, text=text, texttemplate="%{text}", textfont={"size": 11},
                             colorscale=colorscale, reversescale=reverse, zmin=zmin, zmax=zmax, name=title,
                             colorbar={"title": {"text": unit}, "x": colorbar_x, "len": 0.9, "thickness": 12},
                             hovertemplate="%{y}, |λ| ∈ %{x}<br>%{text}<extra>" + title + "</extra>"), row=1, col=col)
    fig.update_yaxes(autorange="reversed", row=1, col=col)
    fig.update_xaxes(title_text="magnitude [r_min, r_max]", row=1, col=col)


def _panels(titles: list[str], height: int) -> go.Figure:
    fig = make_subplots(rows=1, cols=len(titles), subplot_titles=titles, horizontal_spacing=0.16)
    fig.update_layout(height=height, margin={"t": 60, "l": 70, "r": 30, "b": 50})
    return fig


def _bar_x(col: int, n: int) -> float:
    """The x of panel ``col``'s colour bar: just right of the panel (paper coordinates)."""
    width = (1 - 0.16 * (n - 1)) / n
    return (col - 1) * (width + 0.16) + width + 0.01


def regime_heatmaps(grids: dict, paper: dict | None = None, *, n_seeds: dict | None = None,
                    height: int = 400) -> go.Figure:
    """One Table II heatmap per regime (``grids``: regime -> :func:`sweeps.table2_grid`), and the
    paper's when ``paper`` is given, side by side, each on its own colour scale; the cells say the
    mean ± std over seeds and how many seeds beat persistence."""
    panels = [(f"{r} regime" + (f" ({n_seeds[r]} seeds)" if n_seeds and n_seeds.get(r) else ""), g)
              for r, g in grids.items()] + ([("paper, Table II", paper)] if paper else [])
    fig = _panels([t for t, _ in panels], height)
    for c, (title, g) in enumerate(panels, 1):
        _heatmap(fig, _z(g["mean"]), cell_text(g), col=c, colorbar_x=_bar_x(c, len(panels)), title=title,
                 unit="RMSE (K)")
    fig.update_layout(uirevision="regime-heatmaps")
    return fig


def drift_heatmaps(drifts: dict, *, height: int = 340) -> go.Figure:
    """Per regime (``drifts``: regime -> :func:`sweeps.drift_grid`) the share of eigenvalues still in
    their prior's wedge after training, with the median ``|lambda_learned - lambda_init|`` in each
    cell, on one 0-100 % scale (a share, the same quantity in every panel)."""
    fig = _panels([f"{r} regime: eigenvalues still in the wedge" for r in drifts], height)
    for c, (regime, d) in enumerate(drifts.items(), 1):
        share = [[None if v is None else 100 * v for v in row] for row in d["in_wedge"]]
        text = [["–" if s is None else f"{s:.0f} %<br>median |Δλ| {m:.3f}" for s, m in zip(rs, rm)]
                for rs, rm in zip(share, d["moved_median"])]
        _heatmap(fig, _z(share), text, col=c, colorbar_x=_bar_x(c, len(drifts)), title=f"{regime} regime",
                 unit="% in wedge", reverse=False, zmin=0, zmax=100, colorscale="Blues")
    fig.update_layout(uirevision="drift-heatmaps")
    return fig


def _interval(r: dict) -> str:
    lo, hi = r["ci"]
    end = lambda v, inf: inf if v is None else f"{v:+.2f}"
    return f"{end(lo, '−∞')} to {end(hi, '+∞')}"


def claim_effect(row: dict) -> str:
    """A claim's effect and the interval of its own test, in words (a ``table2_claims`` or
    ``smooth_q_claims`` row); the verdict and the interval agree by construction (``claims``)."""
    r = row["result"]
    if not r:
        return "too few finished models to test"
    level = f"{100 * r['ci_level']:.0f} %"
    if row["family"] == "variance":
        lo, hi = r["ci"]
        span = f"{'0' if lo is None else f'{lo:.2f}'} to {'∞' if hi is None else f'{hi:.2f}'}"
        return f"variance ratio {r['effect']:.2f} ({level}: {span}); {r['n']} pairs"
    unit = "K²" if row["family"] == "mean" else "K"
    seeds = f"{r['n']} pairs" if row["family"] == "mean" else f"{r['n'][0]} + {r['n'][1]} seeds"
    return f"{r['effect']:+.2f} {unit} ({level}: {_interval(r)}); {seeds}"


def claims_frame(rows: list[dict]) -> pd.DataFrame:
    """The paper's claims, short columns: the claim, the verdict with its p, the Hodges-Lehmann shift
    (worse minus better) with its test's interval, and the Benjamini-Hochberg adjusted p."""
    return pd.DataFrame([{"claim": r["claim"], "verdict": r["reading"], "shift and interval": claim_effect(r),
                          "p (BH)": "–" if r.get("p_bh") is None else f"{r['p_bh']:.2g}"} for r in rows])


def claims_side_by_side(by_regime: dict) -> pd.DataFrame:
    """One row per claim, one verdict column per regime (``by_regime``: regime -> claim rows)."""
    regimes = list(by_regime)
    first = by_regime[regimes[0]]
    return pd.DataFrame([{"claim": row["claim"],
                          **{f"{r} regime": f"{by_regime[r][i]['reading']}; {claim_effect(by_regime[r][i])}"
                             for r in regimes}} for i, row in enumerate(first)])


def lesson(summaries: dict, contrast: dict | None) -> str:
    """One paragraph, from the numbers, on what the two regimes' Table IIs teach. ``summaries``:
    regime -> results (``grid``, ``convergence``, ``claim_counts``, ``drift``); ``contrast``:
    :func:`sweeps.regime_contrast` or ``None``."""
    parts = []
    for regime, res in summaries.items():
        g, conv, counts, drift = res["grid"], res.get("convergence") or {}, res.get("claim_counts") or {}, res.get("drift")
        cells = [(g["mean"][i][j], i, j) for i in range(len(PHASES_PI)) for j in range(len(RINGS))
                 if g["mean"][i][j] is not None]
        if not cells:
            continue
        (lo, i0, j0), (hi, i1, j1) = min(cells), max(cells)
        text = (f"In the **{regime}** regime the best cell is Φ = {PHASES_PI[i0]:g}π on {X_LABELS[j0]} "
                f"({lo:.2f} K) and the worst Φ = {PHASES_PI[i1]:g}π on {X_LABELS[j1]} ({hi:.2f} K, "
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
                     f"prior regime against {contrast['ratio_learn']:.1f}x in the learn regime (permutation test over "
                     f"seeds, p = {contrast['p']:.2g}: {contrast['verdict']}).")
        if contrast["verdict"] == "holds":
            parts.append("So the prior is the model's memory while the eigenvalues stay on their ring, and "
                         "training repairs a poor ring once they may learn.")
    return " ".join(parts)
