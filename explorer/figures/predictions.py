"""Predictions page: estimated against measured temperatures over a profile (Fig. 8) and the error."""
from __future__ import annotations

from typing import Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from complexndm_core.common.series import thin_index
from explorer.figures.common import BASELINE_COLORS, COLORS, GUIDE, MEASURED, TARGET_TITLES


def predictions_figure(hours: np.ndarray, y_hat_c: np.ndarray, y_c: np.ndarray, targets: Sequence[str], *,
                       window_starts: np.ndarray | None = None, title: str | None = None,
                       max_points: int = 4000, height: int = 760, baselines: dict | None = None) -> go.Figure:
    """Estimated against measured temperatures (°C) of every target over a whole profile (Fig. 8);
    ``baselines`` (name -> ``(T, 4)`` °C) are drawn as thin grey lines beside the estimate."""
    idx = thin_index(len(hours), max_points)
    fig = make_subplots(rows=len(targets), cols=1, shared_xaxes=True, vertical_spacing=0.04,
                        subplot_titles=[TARGET_TITLES.get(t, t) for t in targets])
    for k, t in enumerate(targets, start=1):
        fig.add_trace(go.Scatter(x=hours[idx], y=y_c[idx, k - 1], mode="lines", name="measured",
                                 legendgroup="measured", showlegend=k == 1, line={"color": MEASURED, "width": 2},
                                 hovertemplate="%{x:.2f} h<br>measured %{y:.2f} °C<extra>" + t + "</extra>"),
                      row=k, col=1)
        fig.add_trace(go.Scatter(x=hours[idx], y=y_hat_c[idx, k - 1], mode="lines", name="estimated",
                                 legendgroup="estimated", showlegend=k == 1,
                                 line={"color": COLORS[k - 1], "width": 1.6, "dash": "dot"},
                                 hovertemplate="%{x:.2f} h<br>estimated %{y:.2f} °C<extra>" + t + "</extra>"),
                      row=k, col=1)
        for j, (name, b) in enumerate((baselines or {}).items()):
            fig.add_trace(go.Scatter(x=hours[idx], y=b[idx, k - 1], mode="lines", name=name, legendgroup=name,
                                     showlegend=k == 1, line={"color": BASELINE_COLORS[j % len(BASELINE_COLORS)],
                                                              "width": 1.0, "dash": "dash"},
                                     hovertemplate="%{x:.2f} h<br>" + name + " %{y:.2f} °C<extra>" + t + "</extra>"),
                          row=k, col=1)
        fig.update_yaxes(title_text="°C", row=k, col=1)
    fig.update_xaxes(title_text="time (h)", row=len(targets), col=1)
    fig.update_layout(title=title, height=height, margin={"l": 50, "r": 10, "t": 60, "b": 40},
                      uirevision="predictions", legend={"orientation": "h", "y": 1.06, "x": 1, "xanchor": "right"})
    return fig


def error_figure(hours: np.ndarray, y_hat_c: np.ndarray, y_c: np.ndarray, targets: Sequence[str], *,
                 max_points: int = 4000, height: int = 340) -> go.Figure:
    """The estimation error (estimated - measured, K) of every target over the profile."""
    idx = thin_index(len(hours), max_points)
    err = y_hat_c - y_c
    fig = go.Figure()
    for k, t in enumerate(targets):
        fig.add_trace(go.Scatter(x=hours[idx], y=err[idx, k], mode="lines", name=t,
                                 line={"color": COLORS[k], "width": 1.3},
                                 hovertemplate="%{x:.2f} h<br>error %{y:+.2f} K<extra>" + t + "</extra>"))
    fig.add_hline(y=0.0, line={"color": GUIDE, "width": 1})
    fig.update_layout(title="Error: estimated − measured (K)", height=height, xaxis_title="time (h)",
                      yaxis_title="K", margin={"l": 50, "r": 10, "t": 50, "b": 40}, uirevision="errors",
                      legend={"orientation": "h", "y": -0.25})
    return fig
