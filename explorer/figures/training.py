"""Training curves: one run's losses, learning rate and validation RMSE, its eigenvalues while it
trains, a grid chunk's models live, and the stored loss curves of a sweep's models."""
from __future__ import annotations

from typing import Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from explorer.figures.common import COLORS, INITIAL
from explorer.figures.plane import fitted_plane, trail_xy


def training_curves(steps: dict, val: dict, *, height: int = 400, uirevision: str = "train-curves") -> go.Figure:
    """Loss curves of a run: the total loss, the inference loss and the smoothness term (log scale),
    the learning rate, and the validation RMSE in K after each epoch.

    ``steps``: numpy columns ``step``, ``loss``, ``l_inf``, ``l_smth``, ``lr`` (already thinned);
    ``val``: ``epoch``, ``step``, ``val_rmse_K``.
    """
    fig = make_subplots(rows=1, cols=3, horizontal_spacing=0.08, column_widths=[0.42, 0.26, 0.32],
                        subplot_titles=("Loss (total, inference, smoothness)", "Learning rate",
                                        "Validation RMSE (K)"))
    x = steps.get("step", np.zeros(0))
    for j, (key, name) in enumerate((("loss", "total loss"), ("l_inf", "inference loss L_inf"),
                                     ("l_smth", "smoothness term L_smth"))):
        y = steps.get(key, np.zeros(0))
        fig.add_trace(go.Scatter(x=x, y=y, mode="lines", name=name, line={"color": COLORS[j], "width": 1.6},
                                 hovertemplate=f"step %{{x}}<br>{name} = %{{y:.4g}}<extra></extra>"), row=1, col=1)
    fig.add_trace(go.Scatter(x=x, y=steps.get("lr", np.zeros(0)), mode="lines", name="learning rate",
                             line={"color": COLORS[3], "width": 1.6},
                             hovertemplate="step %{x}<br>lr = %{y:.3e}<extra></extra>"), row=1, col=2)
    fig.add_trace(go.Scatter(x=val.get("epoch", np.zeros(0)), y=val.get("val_rmse_K", np.zeros(0)),
                             mode="lines+markers", name="validation RMSE (K)",
                             line={"color": COLORS[4], "width": 1.8}, marker={"size": 6},
                             hovertemplate="epoch %{x}<br>val RMSE = %{y:.3f} K<extra></extra>"), row=1, col=3)
    fig.update_yaxes(type="log", dtick=1, exponentformat="power", row=1, col=1)
    fig.update_yaxes(exponentformat="e", row=1, col=2)
    fig.update_xaxes(title_text="training step", row=1, col=1)
    fig.update_xaxes(title_text="training step", row=1, col=2)
    fig.update_xaxes(title_text="epoch", row=1, col=3, rangemode="tozero")
    # the top margin keeps the subplot titles below Plotly's toolbar, which sits in the top right corner;
    # the legend hangs below the x-axis titles (its top 60 px under the plot), the bottom margin holds both
    plot_h = height - 80 - 110
    fig.update_layout(height=height, margin={"l": 50, "r": 10, "t": 80, "b": 110}, uirevision=uirevision,
                      legend={"orientation": "h", "yanchor": "top", "y": -60 / plot_h})
    return fig


def live_eigen_figure(lam_init: np.ndarray | None, lam: np.ndarray | None, trail: np.ndarray | None, *,
                      step: int = 0, config: dict | None = None, height: int = 420,
                      uirevision: str = "train-eigs") -> go.Figure:
    """The eigenvalues during training: initial (open), paths through the snapshots, latest (filled)."""
    pts = [a for a in (lam_init, lam, trail) if a is not None]
    fig = fitted_plane(np.concatenate([np.ravel(a) for a in pts]) if pts else np.zeros(0), config=config,
                 title=f"Eigenvalues at step {step}", height=height, uirevision=uirevision)
    if trail is not None and len(trail) > 1:
        tx, ty = trail_xy(trail)
        fig.add_trace(go.Scatter(x=tx, y=ty, mode="lines", name="path over the snapshots",
                                 line={"color": "rgba(99, 110, 250, 0.35)", "width": 1}, hoverinfo="skip"))
    if lam_init is not None:
        fig.add_trace(go.Scatter(x=lam_init.real, y=lam_init.imag, mode="markers", name="initial λ",
                                 marker={"symbol": "circle-open", "size": 8, "color": INITIAL},
                                 hovertemplate="initial λ = %{x:.4f} %{y:+.4f}i<extra></extra>"))
    if lam is not None:
        fig.add_trace(go.Scatter(x=lam.real, y=lam.imag, mode="markers", name=f"λ at step {step}",
                                 marker={"size": 8, "color": COLORS[0]},
                                 customdata=np.abs(lam),
                                 hovertemplate="λ = %{x:.4f} %{y:+.4f}i<br>|λ| = %{customdata:.4f}<extra></extra>"))
    return fig


def loss_curves_figure(models: list[dict], *, title: str = "training loss", height: int = 340) -> go.Figure:
    """Each model's stored loss curve (``loss_curve`` of a sweep's model record), named by its labels,
    on a log axis; a model's validation RMSE per epoch beside it. Beyond 12 models the names are in
    the hover only, not in a legend."""
    fig = make_subplots(rows=1, cols=2, subplot_titles=[title, "validation RMSE (K) per epoch"],
                        horizontal_spacing=0.1)
    for i, m in enumerate(models):
        name = m.get("name") or ", ".join(f"{k} {m[k]:g}" for k in ("seed", "phase_pi", "r_min", "r_max", "smooth_q")
                                          if m.get(k) is not None)
        c = COLORS[i % len(COLORS)]
        curve = m.get("loss_curve") or {}
        fig.add_trace(go.Scatter(x=curve.get("step", []), y=curve.get("loss", []), mode="lines", name=name,
                                 line={"color": c}, legendgroup=name), row=1, col=1)
        val = m.get("val_rmse_K") or []
        fig.add_trace(go.Scatter(x=list(range(1, len(val) + 1)), y=val, mode="lines+markers", name=name,
                                 line={"color": c}, legendgroup=name, showlegend=False), row=1, col=2)
    fig.update_yaxes(type="log", title_text="loss", row=1, col=1)
    fig.update_xaxes(title_text="step", row=1, col=1)
    fig.update_xaxes(title_text="epoch", row=1, col=2)
    fig.update_layout(height=height, margin={"t": 60, "l": 60, "r": 20, "b": 50},
                      legend={"orientation": "h", "y": -0.3}, showlegend=len(models) <= 12)
    return fig


def grid_live_curves(loss_step: np.ndarray | None, loss: np.ndarray | None, val: np.ndarray | None,
                     labels: Sequence[str], *, height: int = 420) -> go.Figure:
    """The chunk in progress, one colour per model: total loss per step ``loss (S, K)`` at
    ``loss_step (S,)`` (log scale) and validation RMSE (K) per epoch ``val (E, K)``."""
    fig = make_subplots(rows=1, cols=2, horizontal_spacing=0.08,
                        subplot_titles=("Total loss (log scale)", "Validation RMSE (K) after each epoch"))
    for k, name in enumerate(labels):
        color = COLORS[k % len(COLORS)]
        if loss is not None and k < loss.shape[1]:
            fig.add_trace(go.Scatter(x=loss_step, y=loss[:, k], mode="lines", name=name, legendgroup=name,
                                     line={"color": color, "width": 1.3},
                                     hovertemplate=f"{name}<br>step %{{x}}<br>loss = %{{y:.4g}}<extra></extra>"),
                          row=1, col=1)
        if val is not None and k < val.shape[1]:
            fig.add_trace(go.Scatter(x=np.arange(1, val.shape[0] + 1), y=val[:, k], mode="lines+markers", name=name,
                                     legendgroup=name, showlegend=loss is None, line={"color": color, "width": 1.6},
                                     hovertemplate=f"{name}<br>epoch %{{x}}<br>val RMSE = %{{y:.3f}} K<extra></extra>"),
                          row=1, col=2)
    fig.update_xaxes(title_text="training step", row=1, col=1)
    fig.update_yaxes(type="log", exponentformat="power", row=1, col=1)
    fig.update_xaxes(title_text="epoch", rangemode="tozero", row=1, col=2)
    fig.update_yaxes(title_text="K", rangemode="tozero", row=1, col=2)
    # one legend entry per model, right of the plots (scrolling when there are many), clear of the axis titles
    fig.update_layout(height=height, margin={"l": 50, "r": 10, "t": 60, "b": 50}, uirevision="grid-live",
                      legend={"orientation": "v", "x": 1.02, "xanchor": "left", "y": 1, "yanchor": "top",
                              "font": {"size": 11}})
    return fig
