"""Every Plotly figure (and table) of the explorer, built once here and used by the pages.

Eigenvalue hovers show ``|lambda|``, the phase in degrees and in units of pi, the time constant
``tau = -dt / ln|lambda|`` and the period ``2 pi dt / theta`` in seconds (paper sections III-B/C).
Inputs are the numpy columns of :func:`complexndm_core.analysis.describe_eigenvalues`.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pandas as pd
import plotly.graph_objects as go
import streamlit as st
from plotly.colors import qualitative
from plotly.subplots import make_subplots

COLORS = qualitative.Plotly            # one colour per setting or state
RING_FILL = "rgba(99, 110, 250, 0.10)"  # the phase wedge inside the ring
GUIDE = "rgba(120, 120, 120, 0.8)"     # unit circle
CHART_CONFIG = {"displaylogo": False}  # passed to st.plotly_chart(config=...)

def eigen_hover(offset: int = 0) -> str:
    """Hover template of an eigenvalue whose :func:`eigen_customdata` starts at column ``offset``."""
    c = [f"customdata[{offset + j}]" for j in range(5)]
    return (f"|λ| = %{{{c[0]}:.4f}}<br>"
            f"phase = %{{{c[1]}:.2f}}° = %{{{c[2]}:.4f}} π<br>"
            f"τ = %{{{c[3]}:.4~g}} s<br>"
            f"period = %{{{c[4]}:.4~g}} s")


def eigen_customdata(eig: dict) -> np.ndarray:
    """``(N, 5)`` hover columns of :func:`eigen_hover`: |lambda|, phase deg, phase / pi, tau s, period s."""
    return np.stack([eig["magnitude"], eig["phase_deg"], eig["phase_pi"], eig["tau_s"], eig["period_s"]], axis=-1)


def _fmt(v: float) -> str:
    return "∞" if math.isinf(v) else f"{v:.4g}"


def eigen_hover_text(eig: dict, i: int) -> str:
    """The hover lines of eigenvalue ``i`` as text (for traces that stand for one eigenvalue)."""
    return (f"|λ| = {eig['magnitude'][i]:.4f}<br>"
            f"phase = {eig['phase_deg'][i]:.2f}° = {eig['phase_pi'][i]:.4f} π<br>"
            f"τ = {_fmt(eig['tau_s'][i])} s<br>period = {_fmt(eig['period_s'][i])} s")


# --------------------------------------------------------------------------- the complex plane

def _circle(r: float, n: int = 181) -> tuple[np.ndarray, np.ndarray]:
    a = np.linspace(0.0, 2.0 * math.pi, n)
    return r * np.cos(a), r * np.sin(a)


def add_plane_guides(fig: go.Figure, *, r_min: float | None = None, r_max: float | None = None,
                     max_phase: float | None = None, row: int | None = None, col: int | None = None,
                     legend: bool = True) -> None:
    """Unit circle, the ring's radii and the phase wedge ``|theta| <= max_phase`` between them."""
    where = {} if row is None else {"row": row, "col": col}
    if r_min is not None and r_max is not None and max_phase is not None:
        phi = min(max_phase, math.pi)
        a = np.linspace(-phi, phi, 121)
        x = np.concatenate([r_max * np.cos(a), r_min * np.cos(a[::-1]), [r_max * math.cos(-phi)]])
        y = np.concatenate([r_max * np.sin(a), r_min * np.sin(a[::-1]), [r_max * math.sin(-phi)]])
        fig.add_trace(go.Scatter(x=x, y=y, mode="lines", fill="toself", fillcolor=RING_FILL,
                                 line={"width": 0}, hoverinfo="skip", name="ring × phase wedge",
                                 showlegend=legend), **where)
        for r, dash in ((r_min, "dot"), (r_max, "dash")):
            if r > 0:
                cx, cy = _circle(r)
                fig.add_trace(go.Scatter(x=cx, y=cy, mode="lines", line={"color": COLORS[0], "width": 1, "dash": dash},
                                         hoverinfo="skip", name=f"r = {r:g}", showlegend=legend), **where)
    cx, cy = _circle(1.0)
    fig.add_trace(go.Scatter(x=cx, y=cy, mode="lines", line={"color": GUIDE, "width": 1.5},
                             hoverinfo="skip", name="unit circle", showlegend=legend), **where)


def _square_axes(fig: go.Figure, extents: Sequence[float]) -> None:
    """Equal-aspect axes ``[-e, e]`` for subplot i with extent ``extents[i]``."""
    for i, extent in enumerate(extents, start=1):
        sfx = "" if i == 1 else str(i)
        fig.layout[f"xaxis{sfx}"].update(range=[-extent, extent], title="Re", zeroline=True,
                                        constrain="domain")
        fig.layout[f"yaxis{sfx}"].update(range=[-extent, extent], title="Im" if i == 1 else None,
                                        zeroline=True, scaleanchor=f"x{sfx}", scaleratio=1)


def complex_plane(*, r_min: float | None = None, r_max: float | None = None, max_phase: float | None = None,
                  title: str | None = None, extent: float = 1.1, height: int = 520,
                  uirevision: str | None = None) -> go.Figure:
    """An empty complex plane with the unit circle and, when given, the ring and its phase wedge."""
    fig = go.Figure()
    add_plane_guides(fig, r_min=r_min, r_max=r_max, max_phase=max_phase)
    _square_axes(fig, [extent])
    fig.update_layout(title=title, height=height, margin={"l": 40, "r": 10, "t": 50, "b": 40},
                      legend={"orientation": "h", "y": -0.12}, uirevision=uirevision)
    return fig


def add_eigenvalues(fig: go.Figure, eig: dict, *, name: str, symbol: str = "circle",
                    color: str = COLORS[0], size: int = 7, **where) -> None:
    """Eigenvalues as points with the full eigenvalue hover."""
    fig.add_trace(go.Scatter(
        x=eig["re"], y=eig["im"], mode="markers", name=name,
        marker={"symbol": symbol, "color": color, "size": size, "line": {"width": 1.2, "color": color}},
        customdata=eigen_customdata(eig),
        hovertemplate="λ = %{x:.4f} %{y:+.4f}i<br>" + eigen_hover() + f"<extra>{name}</extra>"), **where)


def ring_figure(ring, *, title: str | None = None, uirevision: str | None = None) -> go.Figure:
    """The sampled eigenvalues (filled) and their conjugates (open) on the plane with the ring."""
    fig = complex_plane(r_min=ring.r_min, r_max=ring.r_max, max_phase=ring.max_phase, title=title,
                        uirevision=uirevision)
    size = 7 if ring.n_unique <= 128 else 5
    add_eigenvalues(fig, ring.unique, name="λ (sampled)", symbol="circle", size=size)
    add_eigenvalues(fig, ring.conj, name="conj(λ)", symbol="circle-open", color=COLORS[1], size=size)
    return fig


# --------------------------------------------------------------------------- densities

def density_histogram(samples: np.ndarray, low: float, high: float, *, title: str, x_title: str,
                      height: int = 300) -> go.Figure:
    """Histogram of ``samples`` as a density, against the uniform density on ``[low, high]``."""
    n = int(np.size(samples))
    bins = int(np.clip(round(math.sqrt(n)), 5, 40))
    dens = 1.0 / (high - low)
    fig = go.Figure()
    fig.add_trace(go.Histogram(x=samples, histnorm="probability density", name="sample",
                               xbins={"start": low, "end": high, "size": (high - low) / bins},
                               marker={"color": COLORS[0], "opacity": 0.75},
                               hovertemplate="%{x}<br>density %{y:.3f}<extra></extra>"))
    fig.add_trace(go.Scatter(x=[low, low, high, high], y=[0.0, dens, dens, 0.0], mode="lines",
                             name="uniform density", line={"color": COLORS[1], "width": 2, "dash": "dash"},
                             hovertemplate=f"uniform density {dens:.3f}<extra></extra>"))
    fig.update_layout(title=title, height=height, bargap=0.02, margin={"l": 40, "r": 10, "t": 50, "b": 40},
                      xaxis_title=x_title, yaxis_title="density", showlegend=True,
                      legend={"orientation": "h", "y": -0.3})
    return fig


def r2_histogram(ring) -> go.Figure:
    s = ring.stats
    return density_histogram(s.r2, ring.r_min ** 2, ring.r_max ** 2, x_title="|λ|²",
                             title=f"|λ|² vs U(r_min², r_max²): KS D = {s.ks_r2:.3f}, p = {s.p_r2:.2g}")


def phase_histogram(ring) -> go.Figure:
    s = ring.stats
    return density_histogram(s.phase / math.pi, 0.0, ring.max_phase / math.pi, x_title="phase θ / π",
                             title=f"phase vs U(0, Φ): KS D = {s.ks_phase:.3f}, p = {s.p_phase:.2g}")


def eigen_table(eig: dict) -> pd.DataFrame:
    """One row per eigenvalue: magnitude, phase, time constant and period (sortable in st.dataframe)."""
    return pd.DataFrame({
        "|λ|": eig["magnitude"], "phase (°)": eig["phase_deg"], "phase (π)": eig["phase_pi"],
        "τ (s)": eig["tau_s"], "period (s)": eig["period_s"], "Re λ": eig["re"], "Im λ": eig["im"],
    })


def eigen_table_config() -> dict:
    """Column formats of :func:`eigen_table` for ``st.dataframe(column_config=...)``."""
    num = st.column_config.NumberColumn
    return {"|λ|": num(format="%.4f"), "phase (°)": num(format="%.2f"), "phase (π)": num(format="%.4f"),
            "τ (s)": num(format="%.4g", help="-dt / ln|λ|"), "period (s)": num(format="%.4g", help="2π dt / θ"),
            "Re λ": num(format="%.4f"), "Im λ": num(format="%.4f")}


# --------------------------------------------------------------------------- trajectories

def spiral_figure(panels: Sequence[tuple[str, np.ndarray, dict]], *, r_min: float | None = None,
                  r_max: float | None = None, max_phases: Sequence[float] | None = None, trail: int = 6,
                  frame_ms: int = 120, height: int = 480) -> go.Figure:
    """Trajectories in the complex plane, one panel per setting, with a time slider and Play.

    Args:
      panels: ``(title, states, eig)``: complex ``(L+1, N)`` states of N eigenvalues described by
        ``eig`` (describe_eigenvalues columns). Every panel must have the same L and N.
      max_phases: the phase bound of each panel, for its wedge.
      trail: the animated tail: the last ``trail`` steps before the current one.
    Static traces draw each whole trajectory faintly; the frames move the heads x_t and their tails.
    """
    k = len(panels)
    length = panels[0][1].shape[0] - 1
    n = panels[0][1].shape[1]
    fig = make_subplots(rows=1, cols=k, subplot_titles=[p[0] for p in panels], horizontal_spacing=0.06)
    extents = [max(1.1, 1.05 * float(np.nanmax(np.abs(p[1])))) for p in panels]   # each panel its own
    animated = []   # indices of the tail and head traces of every panel: what the frames update
    for c, (_, states, eig) in enumerate(panels, start=1):
        phi = None if max_phases is None else max_phases[c - 1]
        add_plane_guides(fig, r_min=r_min, r_max=r_max, max_phase=phi, row=1, col=c, legend=False)
        for i in range(n):
            fig.add_trace(go.Scatter(
                x=states[:, i].real, y=states[:, i].imag, mode="lines+markers", opacity=0.35,
                line={"color": COLORS[i % len(COLORS)], "width": 1}, marker={"size": 3},
                name=f"state {i}", showlegend=False,
                hovertemplate=f"state {i}, t = %{{pointNumber}}<br>x = %{{x:.3f}} %{{y:+.3f}}i<br>"
                              + eigen_hover_text(eig, i) + "<extra></extra>"), row=1, col=c)
        tail_x, tail_y = _tails(states, 0, trail)
        fig.add_trace(go.Scatter(x=tail_x, y=tail_y, mode="lines", line={"color": "black", "width": 2},
                                 hoverinfo="skip", showlegend=False, name="tail"), row=1, col=c)
        animated.append(len(fig.data) - 1)
        fig.add_trace(go.Scatter(
            x=states[0].real, y=states[0].imag, mode="markers", name="x_t", showlegend=False,
            marker={"size": 10, "color": [COLORS[i % len(COLORS)] for i in range(n)],
                    "line": {"width": 1.5, "color": "black"}},
            customdata=np.concatenate([np.abs(states[0])[:, None], eigen_customdata(eig)], axis=-1),
            hovertemplate="|x_t| = %{customdata[0]:.3f}<br>" + eigen_hover(1) + "<extra>x_t</extra>"), row=1, col=c)
        animated.append(len(fig.data) - 1)

    frames = []
    for t in range(length + 1):
        data = []
        for _, states, eig in panels:
            tx, ty = _tails(states, t, trail)
            data.append(go.Scatter(x=tx, y=ty))
            cd = np.concatenate([np.abs(states[t])[:, None], eigen_customdata(eig)], axis=-1)
            data.append(go.Scatter(x=states[t].real, y=states[t].imag, customdata=cd))
        frames.append(go.Frame(data=data, traces=animated, name=str(t)))
    fig.frames = frames

    anim = {"mode": "immediate", "frame": {"duration": 0, "redraw": False}, "transition": {"duration": 0}}
    fig.update_layout(
        height=height, margin={"l": 40, "r": 10, "t": 40, "b": 10}, uirevision="spirals",
        updatemenus=[{"type": "buttons", "direction": "left", "x": 0.0, "y": -0.08, "xanchor": "left",
                      "yanchor": "top", "showactive": False, "pad": {"t": 0, "r": 10},
                      "buttons": [
                          {"label": "▶ Play", "method": "animate",
                           "args": [None, {"frame": {"duration": frame_ms, "redraw": False},
                                           "transition": {"duration": 0}, "fromcurrent": True, "mode": "immediate"}]},
                          {"label": "❚❚ Pause", "method": "animate", "args": [[None], anim]}]}],
        sliders=[{"active": 0, "x": 0.16, "len": 0.84, "y": -0.08, "yanchor": "top", "pad": {"t": 0},
                  "currentvalue": {"prefix": "t = ", "visible": True, "xanchor": "left",
                                   "font": {"color": "#444", "size": 13}},
                  "font": {"color": "rgba(0,0,0,0)"}, "ticklen": 2,
                  "steps": [{"label": str(t), "method": "animate", "args": [[str(t)], anim]}
                            for t in range(length + 1)]}])
    _square_axes(fig, extents)
    return fig


def _tails(states: np.ndarray, t: int, trail: int) -> tuple[np.ndarray, np.ndarray]:
    """The last ``trail`` steps up to ``t`` of every state, joined by NaN gaps: flat x and y."""
    seg = states[max(0, t - trail): t + 1]                        # (m, N)
    gap = np.full((1, seg.shape[1]), np.nan + 0j)
    flat = np.concatenate([seg, gap], axis=0).T.reshape(-1)        # state-major, NaN between states
    return flat.real, flat.imag


def line_chart(x: np.ndarray, series: dict[str, np.ndarray], *, title: str, x_title: str, y_title: str,
               points: dict[str, tuple[float, float]] | None = None, log_y: bool = False,
               hover: str = "%{y:.4g}", height: int = 320, colors: Sequence[str] = COLORS,
               point_colors: Sequence[str] | None = None, uirevision: str | None = None) -> go.Figure:
    """Lines ``series[name]`` over ``x``; ``points`` marks named single points (e.g. chosen settings).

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
    return fig


def response_figure(panels: Sequence[tuple[str, np.ndarray, dict]], *, dt_s: float, height: int = 340) -> go.Figure:
    """Normalised real step responses, one panel per setting and one line per eigenvalue.

    ``panels``: ``(title, response, eig)`` with real ``(L+1, N)`` responses (1 = steady state).
    """
    k = len(panels)
    fig = make_subplots(rows=1, cols=k, subplot_titles=[p[0] for p in panels], shared_yaxes=True,
                        horizontal_spacing=0.04)
    for c, (_, resp, eig) in enumerate(panels, start=1):
        t = np.arange(resp.shape[0])
        for i in range(resp.shape[1]):
            fig.add_trace(go.Scatter(
                x=t, y=resp[:, i], mode="lines", line={"color": COLORS[i % len(COLORS)], "width": 1.5},
                showlegend=False, name=f"state {i}",
                hovertemplate=f"state {i}, t = %{{x}} ({dt_s:g} s/step)<br>Re x_t / Re x_∞ = %{{y:.3f}}<br>"
                              + eigen_hover_text(eig, i) + "<extra></extra>"), row=1, col=c)
        fig.add_hline(y=1.0, line={"color": GUIDE, "dash": "dash", "width": 1}, row=1, col=c)
        fig.update_xaxes(title_text="step t", row=1, col=c)
    fig.update_yaxes(title_text="Re x_t / Re x_∞", row=1, col=1)
    fig.update_layout(height=height, margin={"l": 40, "r": 10, "t": 40, "b": 40}, uirevision="responses")
    return fig
