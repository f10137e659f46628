"""The paper's experiments (Paper and Train a grid pages): Table II as heatmaps in each regime with
each cell's convergence, the eigenvalues' drift from their ring, and Fig. 9's densities, from the
results objects of :mod:`complexndm_core.sweeps`.

Table II's heatmaps take their own colour scale each by default (a bench in the learn regime spans
about 1 K, the paper's table 5 K: on one shared scale the first is a single colour), or one scale for
all (``shared=True``), which compares levels across panels; every panel's title names its range."""
from __future__ import annotations

import math

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from complexndm_core.sweeps import PHASES_PI, RINGS
from explorer.figures.common import COLORS

X_LABELS = [f"[{lo:g}, {hi:g}]" for lo, hi in RINGS]
Y_LABELS = [f"Φ = {p:g}π" for p in PHASES_PI]


def _z(rows) -> list:
    return [[np.nan if v is None else v for v in row] for row in rows]


def cell_text(grid: dict, paper: dict | None = None) -> list:
    """Per cell: ``"mean ± std"``, ``"k/n beat"`` (of its ``n`` seeds, ``k`` beat persistence) from the
    grid's own counts, and the
    paper's number when ``paper`` is given; ``"–"`` where the cell has no model."""
    out = []
    for i in range(len(PHASES_PI)):
        row = []
        for j in range(len(RINGS)):
            m, s = grid["mean"][i][j], grid["std"][i][j]
            text = "–" if m is None else f"{m:.2f}" + ("" if s is None else f" ± {s:.2f}")
            n, beat = (grid.get("n") or [[None] * 4] * 3)[i][j], (grid.get("beat") or [[None] * 4] * 3)[i][j]
            if m is not None and n and beat is not None:
                text += f"<br>{beat}/{n} beat"
            if paper is not None:
                text += f"<br>paper {paper['mean'][i][j]:.2f}"
            row.append(text)
        out.append(row)
    return out


def _heatmap(fig, z, text, *, col: int, colorbar_x: float, title: str, unit: str, reverse: bool = True,
             zmin=None, zmax=None, colorscale: str = "Viridis", showscale: bool = True) -> None:
    fig.add_trace(go.Heatmap(z=z, x=X_LABELS, y=Y_LABELS, text=text, texttemplate="%{text}", textfont={"size": 10},
                             colorscale=colorscale, reversescale=reverse, zmin=zmin, zmax=zmax, name=title,
                             showscale=showscale,
                             colorbar={"title": {"text": unit}, "x": colorbar_x, "len": 0.9, "thickness": 12},
                             hovertemplate="%{y}, |λ| ∈ %{x}<br>%{text}<extra>" + title + "</extra>"), row=1, col=col)
    fig.update_yaxes(autorange="reversed", row=1, col=col)
    fig.update_xaxes(title_text="magnitude [r_min, r_max]", row=1, col=col)


def _panels(titles: list[str], height: int) -> go.Figure:
    fig = make_subplots(rows=1, cols=len(titles), subplot_titles=titles, horizontal_spacing=0.16)
    fig.update_layout(height=height, margin={"t": 80, "l": 70, "r": 30, "b": 50})
    return fig


def _bar_x(col: int, n: int) -> float:
    """The x of panel ``col``'s colour bar: just right of the panel (paper coordinates)."""
    width = (1 - 0.16 * (n - 1)) / n
    return (col - 1) * (width + 0.16) + width + 0.01


def _span(grid: dict) -> tuple[float, float] | None:
    """The lowest and highest cell mean of a grid (``None`` without one)."""
    values = [v for row in grid["mean"] for v in row if v is not None]
    return (min(values), max(values)) if values else None


def regime_heatmaps(grids: dict, paper: dict | None = None, *, n_seeds: dict | None = None,
                    shared: bool = False, height: int = 440) -> go.Figure:
    """One Table II heatmap per regime (``grids``: regime -> :func:`sweeps.table2_grid`), and the
    paper's when ``paper`` is given, side by side; the cells say the mean ± std over seeds and how
    many seeds beat persistence ("k/n beat"). Each panel has its own colour scale and colour bar,
    or with ``shared`` one scale over every panel and one colour bar; each title names the panel's
    range of means (K)."""
    panels = [(f"{r} regime" + (f" ({n_seeds[r]} seeds)" if n_seeds and n_seeds.get(r) else ""), g)
              for r, g in grids.items()] + ([("paper, Table II", paper)] if paper else [])
    spans = [_span(g) for _, g in panels]
    known = [s for s in spans if s is not None]
    common = (min(s[0] for s in known), max(s[1] for s in known)) if shared and known else None
    fig = _panels([t + ("" if s is None else f"<br><sup>{s[0]:.2f} to {s[1]:.2f} K</sup>")
                   for (t, _), s in zip(panels, spans)], height)
    for c, (title, g) in enumerate(panels, 1):
        bar = _bar_x(len(panels), len(panels)) if common else _bar_x(c, len(panels))
        _heatmap(fig, _z(g["mean"]), cell_text(g), col=c, colorbar_x=bar, title=title,
                 unit="RMSE (K)" + (", all panels" if common else ""), zmin=common[0] if common else None,
                 zmax=common[1] if common else None, showscale=not common or c == len(panels))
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


def keep_cells(fig: go.Figure, phases_pi, rings) -> go.Figure:
    """``fig``'s Table II heatmaps with only the rows of ``phases_pi`` and the columns of ``rings``
    (a grid that trained some cells leaves the others out rather than showing them empty)."""
    rows = [i for i, p in enumerate(PHASES_PI) if p in set(phases_pi)]
    cols = [j for j, r in enumerate(RINGS) if tuple(r) in {tuple(x) for x in rings}]
    for tr in fig.data:
        if isinstance(tr, go.Heatmap) and tr.z is not None and len(tr.z) == len(PHASES_PI):
            pick = lambda m: None if m is None else [[m[i][j] for j in cols] for i in rows]
            tr.update(z=pick(tr.z), text=pick(tr.text), x=[X_LABELS[j] for j in cols], y=[Y_LABELS[i] for i in rows])
    return fig
