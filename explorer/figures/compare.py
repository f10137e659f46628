"""Compare runs page: several runs' curves on one chart and their eigenvalues as small multiples."""
from __future__ import annotations

import math

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from explorer.figures.common import COLORS, INITIAL, hide_unused_axes
from explorer.figures.plane import add_plane_guides, fit_plane


def compare_curves(records, *, height: int = 360) -> go.Figure:
    """Validation RMSE (K) per epoch and total loss per step (log scale) of several runs, one colour
    each (``records``: :class:`explorer.compare.RunRecord`)."""
    fig = make_subplots(rows=1, cols=2, horizontal_spacing=0.08,
                        subplot_titles=("Validation RMSE (K) after each epoch", "Total loss (log scale)"))
    for j, rec in enumerate(records):
        color = COLORS[j % len(COLORS)]
        fig.add_trace(go.Scatter(x=rec.val_epoch, y=rec.val_rmse_K, mode="lines+markers", name=rec.name,
                                 legendgroup=rec.name, line={"color": color, "width": 1.8}, marker={"size": 5},
                                 hovertemplate=f"{rec.name}<br>epoch %{{x}}<br>val RMSE = %{{y:.3f}} K<extra></extra>"),
                      row=1, col=1)
        fig.add_trace(go.Scatter(x=rec.loss_step, y=rec.loss, mode="lines", name=rec.name, legendgroup=rec.name,
                                 showlegend=False, line={"color": color, "width": 1.3},
                                 hovertemplate=f"{rec.name}<br>step %{{x}}<br>loss = %{{y:.4g}}<extra></extra>"),
                      row=1, col=2)
    fig.update_xaxes(title_text="epoch", row=1, col=1)
    fig.update_yaxes(title_text="K", rangemode="tozero", row=1, col=1)
    fig.update_xaxes(title_text="training step", row=1, col=2)
    fig.update_yaxes(type="log", exponentformat="power", row=1, col=2)
    plot_h = height - 60 - 110
    fig.update_layout(height=height, margin={"l": 50, "r": 10, "t": 60, "b": 110}, uirevision="compare-curves",
                      legend={"orientation": "h", "yanchor": "top", "y": -60 / plot_h})   # below the x titles
    return fig


ROW_GAP_PX = 90      # between rows of planes: the x tick labels and "Re" of a row, then the next row's titles


def compare_eigen_figure(records, *, cols: int = 4, height: int = 300) -> go.Figure:
    """Small multiples of the complex plane, one per run, on the same axes (fitted to every run's
    initial and learned eigenvalues): each run's initial ring and wedge, initial eigenvalues (open)
    and learned ones (filled). Rows are :data:`ROW_GAP_PX` apart, so a title never sits on the axis
    above it."""
    k = len(records)
    cols = min(cols, k)
    n_rows = math.ceil(k / cols)
    total = height * n_rows + 110
    plot_h = total - 50 - 100
    fig = make_subplots(rows=n_rows, cols=cols, subplot_titles=[short_name(r.name) for r in records],
                        horizontal_spacing=0.05, vertical_spacing=min(0.5, ROW_GAP_PX / plot_h) if n_rows > 1 else 0.0)
    for c, rec in enumerate(records, start=1):
        at = {"row": (c - 1) // cols + 1, "col": (c - 1) % cols + 1}
        cfg = rec.config
        add_plane_guides(fig, r_min=cfg.r_min, r_max=cfg.r_max, max_phase=cfg.max_phase, legend=False, **at)
        fig.add_trace(go.Scatter(x=rec.lam_init.real, y=rec.lam_init.imag, mode="markers", name="initial λ",
                                 legendgroup="init", showlegend=c == 1,
                                 marker={"symbol": "circle-open", "size": 7, "color": INITIAL},
                                 hovertemplate="initial λ = %{x:.4f} %{y:+.4f}i<extra></extra>"), **at)
        fig.add_trace(go.Scatter(x=rec.lam.real, y=rec.lam.imag, mode="markers", name="learned λ",
                                 legendgroup="learned", showlegend=c == 1,
                                 marker={"size": 7, "color": COLORS[(c - 1) % len(COLORS)]},
                                 hovertemplate="learned λ = %{x:.4f} %{y:+.4f}i<extra></extra>"), **at)
    xr, yr = fit_plane(np.concatenate([np.concatenate([r.lam_init, r.lam]) for r in records]))
    for i in range(1, k + 1):
        sfx = "" if i == 1 else str(i)
        fig.layout[f"xaxis{sfx}"].update(range=xr, title="Re", constrain="domain")
        fig.layout[f"yaxis{sfx}"].update(range=yr, title="Im" if (i - 1) % cols == 0 else None,
                                        scaleanchor=f"x{sfx}", scaleratio=1)
    hide_unused_axes(fig, k, n_rows * cols)
    fig.update_annotations(font_size=13)
    fig.update_layout(height=total, margin={"l": 40, "r": 10, "t": 50, "b": 100}, uirevision="compare-eigs",
                      legend={"orientation": "h", "yanchor": "top", "y": -55 / plot_h})  # below "Re"
    return fig


def short_name(name: str, width: int = 22) -> str:
    """A run's name for a small plane's title: the last part of a grid path (``grid/model`` ->
    ``model``), cut to ``width`` characters with an ellipsis."""
    last = name.rsplit("/", 1)[-1]
    return last if len(last) <= width else last[:width - 1] + "…"
