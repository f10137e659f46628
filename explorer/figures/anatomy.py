"""Figures of the "Where it errs" page (``complexndm_core.readouts.anatomy``): RMSE by step in the window, error
by operating point, one window's estimates and its modes' terms."""
from __future__ import annotations

from typing import Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from explorer.figures.common import BASELINE_COLORS, COLORS, MEASURED, SELECTED, TARGET_TITLES

METHOD_COLORS = {"complexNDM": COLORS[0], "persistence": BASELINE_COLORS[0], "linear": BASELINE_COLORS[1],
                 "measured": MEASURED}
NOT_TRAINED = SELECTED                      # marks bins the training profiles never visited
CORNER = 0.18                               # where that mark sits: this share of a bin in from its top right


def _row(targets: Sequence[str], shared_y: bool = False, spacing: float = 0.05):
    return make_subplots(rows=1, cols=len(targets), subplot_titles=[TARGET_TITLES.get(t, t) for t in targets],
                         shared_yaxes=shared_y, horizontal_spacing=spacing)


def by_step_figure(by_step: dict, targets: Sequence[str], *, marks: Sequence[int] = (), log_y: bool = True,
                   height: int = 380) -> go.Figure:
    """RMSE (K) against the step ``k`` in the window, one panel per target, one line per method:
    ``by_step`` is method -> ``(L, n_targets)``; ``marks`` are steps drawn as vertical guides."""
    L = next(iter(by_step.values())).shape[0]
    k = np.arange(1, L + 1)
    fig = _row(targets)
    for j, t in enumerate(targets, start=1):
        for m, v in by_step.items():
            fig.add_trace(go.Scatter(x=k, y=v[:, j - 1], mode="lines", name=m, legendgroup=m, showlegend=j == 1,
                                     line={"color": METHOD_COLORS.get(m), "width": 2 if m == "complexNDM" else 1.4},
                                     hovertemplate="k = %{x}<br>%{y:.3f} K<extra>" + m + "</extra>"), row=1, col=j)
        for s in marks:
            fig.add_vline(x=s, line={"color": "rgba(120,120,120,0.5)", "width": 1, "dash": "dot"}, row=1, col=j)
        fig.update_xaxes(title_text="step k in the window", row=1, col=j)
        if log_y:
            fig.update_yaxes(type="log", row=1, col=j)
    fig.update_yaxes(title_text="RMSE (K)", row=1, col=1)
    fig.update_layout(height=height, margin={"l": 50, "r": 10, "t": 50, "b": 40}, uirevision="by-step",
                      legend={"orientation": "h", "y": -0.22})
    return fig


def _centres(edges: np.ndarray) -> np.ndarray:
    return 0.5 * (edges[1:] + edges[:-1])


def operating_heatmaps(bins, values: np.ndarray, targets: Sequence[str], *, title: str, z_title: str,
                       diverging: bool = False, height: int = 420) -> go.Figure:
    """One heatmap per target over speed (x) and torque (y): ``values (n_speed, n_torque, n_targets)``,
    the number of test samples written in each bin, and a small red cross in the top right corner of
    each bin that holds test samples but was never visited by the training profiles, clear of the
    number (``bins``: ``anatomy.Bins`` of speed x torque)."""
    xs, ys = _centres(bins.edges[0]), _centres(bins.edges[1])
    corner_x = bins.edges[0][1:] - CORNER * np.diff(bins.edges[0])       # inside each bin, near its top right
    corner_y = bins.edges[1][1:] - CORNER * np.diff(bins.edges[1])
    fig = _row(targets, shared_y=True, spacing=0.03)
    finite = values[np.isfinite(values)]
    top = float(np.max(np.abs(finite))) if finite.size else 1.0
    un_x, un_y = np.nonzero((bins.count > 0) & ~bins.visited)
    for j, t in enumerate(targets, start=1):
        z = values[:, :, j - 1].T                                          # rows: torque, columns: speed
        text = np.where(bins.count.T > 0, bins.count.T.astype(str), "")
        fig.add_trace(go.Heatmap(
            x=xs, y=ys, z=z, text=text, texttemplate="%{text}", textfont={"size": 9},
            colorscale="RdBu_r" if diverging else "Viridis", zmin=-top if diverging else 0.0, zmax=top,
            showscale=j == len(targets), colorbar={"title": {"text": z_title}},
            customdata=bins.count.T,
            hovertemplate="speed %{x:.0f} rpm<br>torque %{y:.1f} Nm<br>%{z:.3f} K<br>%{customdata} samples"
                          "<extra>" + t + "</extra>"), row=1, col=j)
        fig.add_trace(go.Scatter(x=corner_x[un_x], y=corner_y[un_y], mode="markers", name="never in training",
                                 legendgroup="un", showlegend=j == 1 and len(un_x) > 0,
                                 marker={"symbol": "x-thin", "size": 7, "line": {"width": 2, "color": NOT_TRAINED}},
                                 hoverinfo="skip"), row=1, col=j)
        fig.update_xaxes(title_text="motor speed (rpm)", row=1, col=j)
    fig.update_yaxes(title_text="torque (Nm)", row=1, col=1)
    fig.update_layout(title=title, height=height, margin={"l": 60, "r": 10, "t": 70, "b": 40},
                      uirevision="operating", legend={"orientation": "h", "y": -0.2})
    return fig


def coolant_figure(bins, targets: Sequence[str], *, height: int = 360) -> go.Figure:
    """RMSE (K) of every method in each coolant-temperature bin, one panel per target; the bins the
    training profiles never visited are shaded, and each point's hover gives its sample count."""
    x = _centres(bins.edges[0])
    fig = _row(targets)
    width = float(bins.edges[0][1] - bins.edges[0][0])
    for j, t in enumerate(targets, start=1):
        for m, v in bins.rmse_K.items():
            fig.add_trace(go.Scatter(x=x, y=v[:, j - 1], mode="lines+markers", name=m, legendgroup=m,
                                     showlegend=j == 1, line={"color": METHOD_COLORS.get(m)}, customdata=bins.count,
                                     hovertemplate="coolant %{x:.1f} °C<br>%{y:.3f} K<br>%{customdata} samples"
                                                   "<extra>" + m + "</extra>"), row=1, col=j)
        for i in np.flatnonzero(~bins.visited):
            fig.add_vrect(x0=x[i] - width / 2, x1=x[i] + width / 2, fillcolor="rgba(214, 39, 40, 0.12)",
                          line_width=0, row=1, col=j)
        fig.update_xaxes(title_text="coolant (°C)", row=1, col=j)
    fig.update_yaxes(title_text="RMSE (K)", row=1, col=1)
    fig.update_layout(height=height, margin={"l": 50, "r": 10, "t": 50, "b": 40}, uirevision="coolant",
                      legend={"orientation": "h", "y": -0.25})
    return fig


def window_figure(minutes: np.ndarray, estimates: dict, y_c: np.ndarray, targets: Sequence[str], *, title: str,
                  height: int = 340) -> go.Figure:
    """One window's estimates of every method (``name -> (L, n_targets)`` °C) against the measurements."""
    fig = _row(targets)
    for j, t in enumerate(targets, start=1):
        fig.add_trace(go.Scatter(x=minutes, y=y_c[:, j - 1], mode="lines", name="measured", legendgroup="measured",
                                 showlegend=j == 1, line={"color": METHOD_COLORS["measured"], "width": 2.5}),
                      row=1, col=j)
        for m, v in estimates.items():
            fig.add_trace(go.Scatter(x=minutes, y=v[:, j - 1], mode="lines", name=m, legendgroup=m, showlegend=j == 1,
                                     line={"color": METHOD_COLORS.get(m), "dash": None if m == "complexNDM" else "dash"},
                                     hovertemplate="%{x:.1f} min<br>%{y:.2f} °C<extra>" + m + "</extra>"),
                          row=1, col=j)
    return _over_window(fig, len(targets), "°C", title, height, "window")


def mode_terms_figure(minutes: np.ndarray, terms: np.ndarray, modes: Sequence[int], targets: Sequence[str], *,
                      title: str, height: int = 340) -> go.Figure:
    """The terms of a few modes (each a conjugate pair) in each temperature over one window:
    ``terms (L, len(modes), n_targets)`` K, mode ``modes[i]`` in column ``i``."""
    fig = _row(targets)
    colors = COLORS
    for j, t in enumerate(targets, start=1):
        for i, n in enumerate(modes):
            fig.add_trace(go.Scatter(x=minutes, y=terms[:, i, j - 1], mode="lines", name=f"mode {n}",
                                     legendgroup=f"m{n}", showlegend=j == 1, line={"color": colors[i % len(colors)]},
                                     hovertemplate="%{x:.1f} min<br>%{y:.3f} K<extra>mode " + str(n) + "</extra>"),
                          row=1, col=j)
    return _over_window(fig, len(targets), "term (K)", title, height, "terms")


def _over_window(fig: go.Figure, n_panels: int, y_title: str, title: str, height: int, revision: str) -> go.Figure:
    """A row of panels over one window: minutes on every x axis, ``y_title`` on the first, the legend below."""
    for j in range(1, n_panels + 1):
        fig.update_xaxes(title_text="minutes into the window", row=1, col=j)
    fig.update_yaxes(title_text=y_title, row=1, col=1)
    fig.update_layout(title=title, height=height, margin={"l": 50, "r": 10, "t": 70, "b": 40},
                      uirevision=revision, legend={"orientation": "h", "y": -0.25})
    return fig
