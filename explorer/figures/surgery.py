"""Figures of the Model surgery page (``complexndm_core.readouts.surgery``): an edited model's estimates beside the
unedited ones, and the mode ablation curve."""
from __future__ import annotations

from typing import Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from complexndm_core.common.series import thin_index
from explorer.figures.anatomy import METHOD_COLORS
from explorer.figures.common import SELECTED, TARGET_TITLES

EDITED = SELECTED


def edited_figure(hours: np.ndarray, y_c: np.ndarray, unedited_c: np.ndarray, edited_c: np.ndarray,
                  targets: Sequence[str], *, title: str, max_points: int = 3000, height: int = 640) -> go.Figure:
    """Measured, unedited and edited estimates (°C, each ``(T, n_targets)``) over a profile, one row per target."""
    idx = thin_index(len(hours), max_points)
    fig = make_subplots(rows=len(targets), cols=1, shared_xaxes=True, vertical_spacing=0.04,
                        subplot_titles=[TARGET_TITLES.get(t, t) for t in targets])
    for j, t in enumerate(targets, start=1):
        for name, v, line in (("measured", y_c, {"color": METHOD_COLORS["measured"], "width": 2}),
                              ("unedited", unedited_c, {"color": METHOD_COLORS["complexNDM"], "width": 1.4, "dash": "dot"}),
                              ("edited", edited_c, {"color": EDITED, "width": 1.6})):
            fig.add_trace(go.Scatter(x=hours[idx], y=v[idx, j - 1], mode="lines", name=name, legendgroup=name,
                                     showlegend=j == 1, line=line,
                                     hovertemplate="%{x:.2f} h<br>%{y:.2f} °C<extra>" + name + "</extra>"), row=j, col=1)
        fig.update_yaxes(title_text="°C", row=j, col=1)
    fig.update_xaxes(title_text="time (h)", row=len(targets), col=1)
    fig.update_layout(title=title, height=height, margin={"l": 50, "r": 10, "t": 60, "b": 40}, uirevision="surgery",
                      legend={"orientation": "h", "y": 1.06, "x": 1, "xanchor": "right"})
    return fig


def ablation_figure(ablation, baselines: dict | None = None, *, height: int = 420) -> go.Figure:
    """Test RMSE (K) against the number of modes kept (the largest shares first), overall and per
    target (``surgery.Ablation``); ``baselines`` (name -> overall test RMSE K) as horizontal lines."""
    fig = go.Figure()
    k = ablation.kept
    fig.add_trace(go.Scatter(x=k, y=ablation.rmse_all_K, mode="lines+markers", name="all four",
                             line={"color": "black", "width": 2.5},
                             customdata=np.concatenate([[-1], ablation.order]),
                             hovertemplate="%{x} modes kept<br>%{y:.3f} K<br>last added: mode %{customdata}"
                                           "<extra>all four</extra>"))
    for j, t in enumerate(ablation.targets):
        fig.add_trace(go.Scatter(x=k, y=ablation.rmse_K[:, j], mode="lines", name=t, line={"width": 1.3},
                                 hovertemplate="%{x} modes kept<br>%{y:.3f} K<extra>" + t + "</extra>"))
    for name, v in (baselines or {}).items():      # a trace, not add_hline: its label would sit wrong on a log axis
        fig.add_trace(go.Scatter(x=[k[0], k[-1]], y=[v, v], mode="lines", name=f"{name} ({v:.2f} K)",
                                 line={"color": METHOD_COLORS.get(name, "grey"), "dash": "dash", "width": 1.5},
                                 hovertemplate=f"{name}: {v:.3f} K<extra></extra>"))
    fig.update_layout(title="The mode ablation curve: only the k modes with the largest shares kept",
                      xaxis_title="modes kept (each with its conjugate)", yaxis_title="test RMSE (K)",
                      yaxis_type="log", xaxis={"dtick": 1 if len(k) <= 33 else None}, height=height,
                      margin={"l": 60, "r": 10, "t": 60, "b": 40},
                      uirevision="ablation")
    return fig
