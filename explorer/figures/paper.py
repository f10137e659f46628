"""The paper's experiments (Paper and Train a grid pages): Table II as heatmaps and Fig. 9's
densities, from the results objects of :mod:`complexndm_core.sweeps`."""
from __future__ import annotations

import math

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from complexndm_core.sweeps import PHASES_PI, RINGS
from explorer.figures.common import COLORS


def _cell_text(mean, std, n=None, beat=None) -> list:
    """``"mean ± std"`` per cell, with ``"<br>k/n beat persistence"`` where ``n`` and ``beat`` are given."""
    text = [[("–" if m is None else f"{m:.2f}" + ("" if s is None else f" ± {s:.2f}")) for m, s in zip(rm, rs)]
            for rm, rs in zip(mean, std)]
    if n is None or beat is None:
        return text
    return [[t + f"<br>{b}/{k} beat persistence" for t, k, b in zip(rt, rn, rb)] for rt, rn, rb in zip(text, n, beat)]


def table2_heatmaps(grid: dict | None, paper: dict, *, n_seeds: int | None = None, height: int = 380) -> go.Figure:
    """Table II as heatmaps, test RMSE (K) mean ± std in each cell: this bench's ``grid``
    (:func:`sweeps.table2_grid`) beside the paper's numbers (``paper`` with ``mean``/``std``), on one
    shared colour scale; the paper's alone when ``grid`` is ``None``."""

    xs = [f"[{lo:g}, {hi:g}]" for lo, hi in RINGS]
    ys = [f"Φ = {p:g}π" for p in PHASES_PI]
    seeds = f" ({n_seeds} seed{'' if n_seeds == 1 else 's'})" if n_seeds else ""
    panels = ([("bench" + seeds, grid)] if grid else []) + [("paper, Table II", paper)]
    fig = make_subplots(rows=1, cols=len(panels), subplot_titles=[t for t, _ in panels], horizontal_spacing=0.14)
    for c, (title, g) in enumerate(panels, 1):
        z = [[np.nan if v is None else v for v in row] for row in g["mean"]]
        fig.add_trace(go.Heatmap(
            z=z, x=xs, y=ys, text=_cell_text(g["mean"], g["std"], g.get("n"), g.get("beat")), texttemplate="%{text}", name=title,
            textfont={"size": 11}, coloraxis="coloraxis", hovertemplate="%{y}, |λ| ∈ %{x}<br>RMSE (K) %{text}<extra>" + title + "</extra>"),
            row=1, col=c)
        fig.update_yaxes(autorange="reversed", row=1, col=c)
        fig.update_xaxes(title_text="magnitude [r_min, r_max]", row=1, col=c)
    fig.update_layout(height=height, margin={"t": 60, "l": 70, "r": 20, "b": 50}, uirevision="table2",
                      coloraxis={"colorscale": "Viridis", "reversescale": True,
                                 "colorbar": {"title": {"text": "RMSE (K)"}}})
    return fig


def kde_figure(q_summary: dict | None, paper: dict, *, height: int = 380) -> go.Figure:
    """Fig. 9: the KDE (Gaussian, Scott's bandwidth; on log MSE, so none of it falls below zero MSE,
    ``sweeps.kde_curve``) of the test MSE over seeds for each ``Q``, with
    every seed's MSE as a rug, beside the paper's ``mean``/``var`` drawn as Gaussians (the paper gives
    only those two numbers, not its curves); the paper's alone when ``q_summary`` is ``None``."""
    log = bool(q_summary) and all((v.get("kde") or {}).get("log") for v in q_summary.values())
    bench = "bench: KDE of test MSE" + (" (estimated on log MSE)" if log else "")
    panels = ([bench] if q_summary else []) + ["paper: normal with its mean and variance"]
    fig = make_subplots(rows=1, cols=len(panels), subplot_titles=panels, horizontal_spacing=0.1)
    colour = {"0": COLORS[1], "0.1": COLORS[0]}
    if q_summary:
        for key, v in sorted(q_summary.items()):
            c = colour.get(key, COLORS[2])
            kde = v.get("kde") or {}
            if kde.get("x"):
                fig.add_trace(go.Scatter(x=kde["x"], y=kde["y"], mode="lines", name=f"Q = {key} (bench)",
                                         line={"color": c, "width": 2},
                                         hovertemplate="MSE %{x:.3f} K²<br>density %{y:.3f}<extra>Q = " + key + "</extra>"),
                              row=1, col=1)
            mses = [m for m in v.get("mse_K2", []) if m is not None and math.isfinite(m)]
            fig.add_trace(go.Scatter(x=mses, y=[0.0] * len(mses), mode="markers", name=f"Q = {key}: each seed",
                                     marker={"symbol": "line-ns-open", "size": 14, "color": c},
                                     hovertemplate="MSE %{x:.3f} K²<extra>Q = " + key + "</extra>"), row=1, col=1)
        fig.update_xaxes(title_text="test MSE (K²)", rangemode="nonnegative", row=1, col=1)
        fig.update_yaxes(title_text="density (1/K²)", row=1, col=1)
    col = len(panels)
    for key, v in sorted(paper.items()):
        m, var = v["mean"], v["var"]
        sd = math.sqrt(var)
        x = np.linspace(m - 4 * sd, m + 4 * sd, 200)
        y = np.exp(-0.5 * ((x - m) / sd) ** 2) / (sd * math.sqrt(2 * math.pi))
        fig.add_trace(go.Scatter(x=x, y=y, mode="lines", name=f"Q = {key} (paper: mean {m:g}, var {var:g})",
                                 line={"color": colour.get(key, COLORS[2]), "dash": "dash"},
                                 hovertemplate="MSE %{x:.3f} K²<extra>paper Q = " + key + "</extra>"), row=1, col=col)
    fig.update_xaxes(title_text="test MSE (K²)", row=1, col=col)
    fig.update_layout(height=height, margin={"t": 60, "l": 60, "r": 20, "b": 50},
                      legend={"orientation": "h", "y": -0.25}, uirevision="fig9")
    return fig
