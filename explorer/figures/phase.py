"""Phase page: state trajectories in the complex plane (animated), line charts of sizes against a
setting, and step responses."""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from explorer.figures.common import (
    COLORS,
    GUIDE,
    eigen_customdata,
    eigen_hover,
    eigen_hover_text,
    hide_unused_axes,
    play_buttons,
    row_spacing,
)
from explorer.figures.plane import add_plane_guides, square_axes

ROW_GAP_PX = 95      # between panel rows: the upper row's tick labels and axis title, the lower row's title


def spiral_figure(panels: Sequence[tuple[str, np.ndarray, dict]], *, r_min: float | None = None,
                  r_max: float | None = None, max_phases: Sequence[float] | None = None, trail: int = 6,
                  frame_ms: int = 120, height: int = 480, max_cols: int = 3) -> go.Figure:
    """Trajectories in the complex plane, one panel per setting, with a time slider and Play.

    At most ``max_cols`` panels a row (``height`` a row), each panel on its own square axes, fitted to
    its trajectories (a unit step settles far out at a small phase and near ½ at Φ = π), the extent
    under its title.

    Args:
      panels: ``(title, states, eig)``: complex ``(L+1, N)`` states of N eigenvalues described by
        ``eig`` (describe_eigenvalues columns). Every panel must have the same L and N.
      max_phases: the phase bound of each panel, for its wedge.
      trail: the animated tail: the last ``trail`` steps before the current one.
    Static traces draw each whole trajectory faintly; the frames move the heads x_t and their tails.
    """
    k = len(panels)
    length = panels[0][1].shape[0] - 1
    cols = min(k, max_cols)
    n_rows = math.ceil(k / cols)
    extents = [max(1.1, 1.05 * float(np.nanmax(np.abs(p[1])))) for p in panels]
    fig = make_subplots(rows=n_rows, cols=cols, horizontal_spacing=0.06,
                        subplot_titles=[f"{p[0]}<br><sup>axes ±{e:.3g}</sup>" for p, e in zip(panels, extents)],
                        vertical_spacing=row_spacing(ROW_GAP_PX, height * n_rows - 50, n_rows))
    animated = []   # indices of the tail and head traces of every panel: what the frames update
    for c, (_, states, eig) in enumerate(panels, start=1):
        phi = None if max_phases is None else max_phases[c - 1]
        at = {"row": (c - 1) // cols + 1, "col": (c - 1) % cols + 1}
        add_plane_guides(fig, r_min=r_min, r_max=r_max, max_phase=phi, legend=False, **at)
        animated += _add_spiral_panel(fig, states, eig, trail, at)

    fig.frames = _spiral_frames(panels, animated, length, trail)

    anim = {"mode": "immediate", "frame": {"duration": 0, "redraw": False}, "transition": {"duration": 0}}
    fig.update_layout(
        height=height * n_rows, margin={"l": 40, "r": 10, "t": 60, "b": 10}, uirevision="spirals",
        updatemenus=play_buttons(frame_ms, y=-0.08 / n_rows),
        sliders=[{"active": 0, "x": 0.16, "len": 0.84, "y": -0.08 / n_rows, "yanchor": "top", "pad": {"t": 0},
                  "currentvalue": {"prefix": "t = ", "visible": True, "xanchor": "left",
                                   "font": {"color": "#444", "size": 13}},
                  "font": {"color": "rgba(0,0,0,0)"}, "ticklen": 2,
                  "steps": [{"label": str(t), "method": "animate", "args": [[str(t)], anim]}
                            for t in range(length + 1)]}])
    square_axes(fig, extents, cols)
    hide_unused_axes(fig, k, n_rows * cols)
    return fig


def _add_spiral_panel(fig: go.Figure, states: np.ndarray, eig, trail: int, at: dict) -> list[int]:
    """One panel's traces at ``at`` (row, col): each whole trajectory faintly, the tail and the heads
    x_0; returns the indices of the tail and head traces, which the frames move."""
    n = states.shape[1]
    for i in range(n):
        fig.add_trace(go.Scatter(
            x=states[:, i].real, y=states[:, i].imag, mode="lines+markers", opacity=0.35,
            line={"color": COLORS[i % len(COLORS)], "width": 1}, marker={"size": 3},
            name=f"state {i}", showlegend=False,
            hovertemplate=f"state {i}, t = %{{pointNumber}}<br>x = %{{x:.3f}} %{{y:+.3f}}i<br>"
                          + eigen_hover_text(eig, i) + "<extra></extra>"), **at)
    tail_x, tail_y = _tails(states, 0, trail)
    fig.add_trace(go.Scatter(x=tail_x, y=tail_y, mode="lines", line={"color": "black", "width": 2},
                             hoverinfo="skip", showlegend=False, name="tail"), **at)
    fig.add_trace(go.Scatter(
        x=states[0].real, y=states[0].imag, mode="markers", name="x_t", showlegend=False,
        marker={"size": 10, "color": [COLORS[i % len(COLORS)] for i in range(n)],
                "line": {"width": 1.5, "color": "black"}},
        customdata=np.concatenate([np.abs(states[0])[:, None], eigen_customdata(eig)], axis=-1),
        hovertemplate="|x_t| = %{customdata[0]:.3f}<br>" + eigen_hover(1) + "<extra>x_t</extra>"), **at)
    return [len(fig.data) - 2, len(fig.data) - 1]


def _spiral_frames(panels, animated: list[int], length: int, trail: int) -> list[go.Frame]:
    """One frame per step ``t = 0..length``: every panel's tail and heads (the traces ``animated``)."""
    frames = []
    for t in range(length + 1):
        data = []
        for _, states, eig in panels:
            tx, ty = _tails(states, t, trail)
            data.append(go.Scatter(x=tx, y=ty))
            cd = np.concatenate([np.abs(states[t])[:, None], eigen_customdata(eig)], axis=-1)
            data.append(go.Scatter(x=states[t].real, y=states[t].imag, customdata=cd))
        frames.append(go.Frame(data=data, traces=animated, name=str(t)))
    return frames


def _tails(states: np.ndarray, t: int, trail: int) -> tuple[np.ndarray, np.ndarray]:
    """The last ``trail`` steps up to ``t`` of every state, joined by NaN gaps: flat x and y."""
    seg = states[max(0, t - trail): t + 1]                        # (m, N)
    gap = np.full((1, seg.shape[1]), np.nan + 0j)
    flat = np.concatenate([seg, gap], axis=0).T.reshape(-1)        # state-major, NaN between states
    return flat.real, flat.imag


def line_chart(x: np.ndarray, series: dict[str, np.ndarray], *, title: str, x_title: str, y_title: str,
               points: dict[str, tuple[float, float]] | None = None, log_y: bool = False,
               hover: str = "%{y:.4g}", height: int = 320, colors: Sequence[str] = COLORS,
               point_colors: Sequence[str] | None = None, uirevision: str | None = None,
               y_from_zero: bool = False) -> go.Figure:
    """Lines ``series[name]`` over ``x``; ``points`` marks named single points (e.g. chosen settings).

    ``y_from_zero``: the y axis starts at 0 (for sizes, which are never negative).

    Lines take ``colors`` in order; points take ``point_colors`` (default: the colours after the lines').
    """
    fig = go.Figure()
    for j, (name, y) in enumerate(series.items()):
        fig.add_trace(go.Scatter(x=x, y=y, mode="lines", name=name, line={"color": colors[j % len(colors)], "width": 2},
                                 hovertemplate=f"{x_title} = %{{x:.4g}}<br>{y_title} = {hover}<extra>{name}</extra>"))
    point_colors = point_colors or [colors[(j + len(series)) % len(colors)] for j in range(len(points or {}))]
    for j, (name, (px, py)) in enumerate((points or {}).items()):
        fig.add_trace(go.Scatter(x=[px], y=[py], mode="markers", name=name,
                                 marker={"size": 11, "color": point_colors[j % len(point_colors)],
                                         "line": {"width": 1, "color": "black"}},
                                 hovertemplate=f"{x_title} = %{{x:.4g}}<br>{y_title} = {hover}<extra>{name}</extra>"))
    fig.update_layout(title=title, height=height, xaxis_title=x_title, yaxis_title=y_title,
                      margin={"l": 40, "r": 10, "t": 50, "b": 40}, uirevision=uirevision,
                      legend={"orientation": "h", "y": -0.25})
    if log_y:
        fig.update_yaxes(type="log")
    elif y_from_zero:
        fig.update_yaxes(rangemode="tozero")
    return fig


def response_figure(panels: Sequence[tuple[str, np.ndarray, dict]], *, dt_s: float, height: int = 340,
                    max_cols: int = 3) -> go.Figure:
    """Normalised real step responses, one panel per setting (``max_cols`` a row, one y axis for all)
    and one line per eigenvalue.

    ``panels``: ``(title, response, eig)`` with real ``(L+1, N)`` responses (1 = steady state).
    """
    k = len(panels)
    cols = min(k, max_cols)
    n_rows = math.ceil(k / cols)
    fig = make_subplots(rows=n_rows, cols=cols, subplot_titles=[p[0] for p in panels], shared_yaxes="all",
                        horizontal_spacing=0.04, vertical_spacing=row_spacing(ROW_GAP_PX, height * n_rows - 80, n_rows))
    for c, (_, resp, eig) in enumerate(panels, start=1):
        at = {"row": (c - 1) // cols + 1, "col": (c - 1) % cols + 1}
        t = np.arange(resp.shape[0])
        for i in range(resp.shape[1]):
            fig.add_trace(go.Scatter(
                x=t, y=resp[:, i], mode="lines", line={"color": COLORS[i % len(COLORS)], "width": 1.5},
                showlegend=False, name=f"state {i}",
                hovertemplate=f"state {i}, t = %{{x}} ({dt_s:g} s/step)<br>Re xₜ / Re x∞ = %{{y:.3f}}<br>"
                              + eigen_hover_text(eig, i) + "<extra></extra>"), **at)
        fig.add_hline(y=1.0, line={"color": GUIDE, "dash": "dash", "width": 1}, **at)
        fig.update_xaxes(title_text="step t", **at)
        if at["col"] == 1:
            fig.update_yaxes(title_text="Re xₜ / Re x∞", **at)
    hide_unused_axes(fig, k, n_rows * cols)
    fig.update_layout(height=height * n_rows, margin={"l": 40, "r": 10, "t": 40, "b": 40}, uirevision="responses")
    return fig
