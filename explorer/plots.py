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

from complexndm_core.benchmark import LENGTHS, PAPER_A800, multi_row_label
from complexndm_core.diagnostics import thin_index
from complexndm_core.sweeps import PHASES_PI, RINGS

COLORS = qualitative.Plotly            # one colour per setting or state
RING_FILL = "rgba(99, 110, 250, 0.10)"  # the phase wedge inside the ring
GUIDE = "rgba(120, 120, 120, 0.8)"     # unit circle
SLIDE_EXPORT = {"format": "png", "width": 1600, "height": 900, "scale": 2, "filename": "complexndm-figure"}
EXPORT_FORMATS = ("png", "svg")        # what the toolbar's camera can save, in the browser (no kaleido)
EXPORT_KEY = "chart_export"            # session-state key of the sidebar's choice among EXPORT_FORMATS


def chart_config(fmt: str | None = None) -> dict:
    """``st.plotly_chart(config=...)`` of every chart: the toolbar's camera saves the chart laid out at
    1600 x 900 (16:9 slide size) as a PNG at scale 2 (3200 x 1800) or an SVG, as ``fmt`` says, else
    as the sidebar's choice (:data:`EXPORT_KEY`). Plotly.js draws both in the browser."""
    fmt = fmt or st.session_state.get(EXPORT_KEY, EXPORT_FORMATS[0])
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"chart export format must be one of {', '.join(EXPORT_FORMATS)} (got {fmt!r})")
    return {"displaylogo": False, "toImageButtonOptions": {**SLIDE_EXPORT, "format": fmt}}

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


def _square_axes(fig: go.Figure, extents: Sequence[float], cols: int | None = None) -> None:
    """Equal-aspect axes ``[-e, e]`` for subplot i with extent ``extents[i]`` (``cols`` panels a row:
    "Im" on the first of each row)."""
    cols = cols or len(extents)
    for i, extent in enumerate(extents, start=1):
        sfx = "" if i == 1 else str(i)
        fig.layout[f"xaxis{sfx}"].update(range=[-extent, extent], title="Re", zeroline=True,
                                        constrain="domain")
        fig.layout[f"yaxis{sfx}"].update(range=[-extent, extent], title="Im" if (i - 1) % cols == 0 else None,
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
    fit_ring(fig, ring.r_min, ring.r_max, ring.max_phase)
    return fig


def fit_ring(fig: go.Figure, r_min: float, r_max: float, max_phase: float, *, most: float = 0.5) -> None:
    """Zoom a one-panel plane onto the ring's wedge ``r_min <= |z| <= r_max, |theta| <= max_phase``
    when it fills less than ``most`` of the full plane's width (Table IV's thin wedge at 1 + 0i)."""
    a = np.linspace(-min(max_phase, math.pi), min(max_phase, math.pi), 61)
    wedge = np.concatenate([r * np.exp(1j * a) for r in (r_min, r_max)])
    xr, yr = fit_plane(wedge, pad=0.15)
    if xr[1] - xr[0] < most * 2.2:
        fig.update_xaxes(range=xr)
        fig.update_yaxes(range=yr)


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

def play_buttons(frame_ms: int, *, y: float) -> list[dict]:
    """Play / Pause buttons for a figure with animation frames (Plotly ``updatemenus``)."""
    pause = {"mode": "immediate", "frame": {"duration": 0, "redraw": False}, "transition": {"duration": 0}}
    play = {"frame": {"duration": frame_ms, "redraw": False}, "transition": {"duration": 0},
            "fromcurrent": True, "mode": "immediate"}
    return [{"type": "buttons", "direction": "left", "x": 0.0, "y": y, "xanchor": "left", "yanchor": "top",
             "showactive": False, "pad": {"t": 0, "r": 10},
             "buttons": [{"label": "▶ Play", "method": "animate", "args": [None, play]},
                         {"label": "❚❚ Pause", "method": "animate", "args": [[None], pause]}]}]


def spiral_figure(panels: Sequence[tuple[str, np.ndarray, dict]], *, r_min: float | None = None,
                  r_max: float | None = None, max_phases: Sequence[float] | None = None, trail: int = 6,
                  frame_ms: int = 120, height: int = 480, max_cols: int = 3) -> go.Figure:
    """Trajectories in the complex plane, one panel per setting, with a time slider and Play.

    At most ``max_cols`` panels a row (``height`` a row), every panel on the same axes.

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
    cols = min(k, max_cols)
    n_rows = math.ceil(k / cols)
    fig = make_subplots(rows=n_rows, cols=cols, subplot_titles=[p[0] for p in panels], horizontal_spacing=0.06,
                        vertical_spacing=0.12 / n_rows)
    extent = max(max(1.1, 1.05 * float(np.nanmax(np.abs(p[1])))) for p in panels)   # one for all panels
    animated = []   # indices of the tail and head traces of every panel: what the frames update
    for c, (_, states, eig) in enumerate(panels, start=1):
        phi = None if max_phases is None else max_phases[c - 1]
        at = {"row": (c - 1) // cols + 1, "col": (c - 1) % cols + 1}
        add_plane_guides(fig, r_min=r_min, r_max=r_max, max_phase=phi, legend=False, **at)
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
        animated.append(len(fig.data) - 1)
        fig.add_trace(go.Scatter(
            x=states[0].real, y=states[0].imag, mode="markers", name="x_t", showlegend=False,
            marker={"size": 10, "color": [COLORS[i % len(COLORS)] for i in range(n)],
                    "line": {"width": 1.5, "color": "black"}},
            customdata=np.concatenate([np.abs(states[0])[:, None], eigen_customdata(eig)], axis=-1),
            hovertemplate="|x_t| = %{customdata[0]:.3f}<br>" + eigen_hover(1) + "<extra>x_t</extra>"), **at)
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
        height=height * n_rows, margin={"l": 40, "r": 10, "t": 40, "b": 10}, uirevision="spirals",
        updatemenus=play_buttons(frame_ms, y=-0.08 / n_rows),
        sliders=[{"active": 0, "x": 0.16, "len": 0.84, "y": -0.08 / n_rows, "yanchor": "top", "pad": {"t": 0},
                  "currentvalue": {"prefix": "t = ", "visible": True, "xanchor": "left",
                                   "font": {"color": "#444", "size": 13}},
                  "font": {"color": "rgba(0,0,0,0)"}, "ticklen": 2,
                  "steps": [{"label": str(t), "method": "animate", "args": [[str(t)], anim]}
                            for t in range(length + 1)]}])
    _square_axes(fig, [extent] * k, cols)
    _hide_unused_axes(fig, k, n_rows * cols)
    return fig


def _hide_unused_axes(fig: go.Figure, used: int, cells: int) -> None:
    """Hide the axes of the empty subplots ``used + 1 .. cells`` of a wrapped grid."""
    for i in range(used + 1, cells + 1):
        fig.layout[f"xaxis{i}"].visible = False
        fig.layout[f"yaxis{i}"].visible = False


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
                        horizontal_spacing=0.04, vertical_spacing=0.2 / n_rows)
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
    _hide_unused_axes(fig, k, n_rows * cols)
    fig.update_layout(height=height * n_rows, margin={"l": 40, "r": 10, "t": 40, "b": 40}, uirevision="responses")
    return fig


# --------------------------------------------------------------------------- runs: shared helpers

TARGET_TITLES = {"pm": "Permanent magnet", "stator_yoke": "Stator yoke", "stator_tooth": "Stator tooth",
                 "stator_winding": "Stator winding"}
MEASURED = "rgba(90, 90, 90, 0.9)"     # measured temperatures
BASELINE_COLORS = ("rgba(160, 120, 40, 0.8)", "rgba(60, 140, 90, 0.8)")   # persistence, linear
INITIAL = "rgba(130, 130, 130, 0.9)"   # eigenvalues at initialisation
SELECTED = "#d62728"                   # the selected eigenvalue


def fit_plane(points: np.ndarray, *, pad: float = 0.12, min_half: float = 0.05) -> tuple[list, list]:
    """Square axis ranges ``([x0, x1], [y0, y1])`` around complex ``points`` (NaN ignored)."""
    z = np.asarray(points).reshape(-1)
    z = z[np.isfinite(z.real) & np.isfinite(z.imag)]
    if z.size == 0:
        return [-1.1, 1.1], [-1.1, 1.1]
    cx, cy = (z.real.min() + z.real.max()) / 2, (z.imag.min() + z.imag.max()) / 2
    half = max(z.real.max() - z.real.min(), z.imag.max() - z.imag.min()) / 2
    half = max(half * (1 + 2 * pad), min_half)
    return [cx - half, cx + half], [cy - half, cy + half]


def _plane(points: np.ndarray, *, config: dict | None, title: str | None, height: int, uirevision: str,
           zoom: bool = True) -> go.Figure:
    ring = {} if config is None else {"r_min": config["r_min"], "r_max": config["r_max"],
                                      "max_phase": config["max_phase"]}
    fig = complex_plane(**ring, title=title, height=height, uirevision=uirevision)
    for tr in fig.data:                       # the guides stay, without legend entries of their own
        tr.showlegend = False
    if zoom:
        xr, yr = fit_plane(points)
        fig.update_xaxes(range=xr)
        fig.update_yaxes(range=yr)
    fig.update_layout(legend={"orientation": "h", "y": -0.2}, margin={"b": 70})   # below the "Re" title
    return fig


def eigen_rows_customdata(rows: dict) -> np.ndarray:
    """The eigenvalue's index (column 0), the hover columns of ``eigen_hover(1)`` and how far it moved (6)."""
    return np.stack([rows["index"].astype(np.float64), rows["magnitude"], rows["phase_deg"], rows["phase_pi"],
                     rows["tau_s"], rows["period_s"], rows["moved"]], axis=-1)


def selected_index(selection) -> int | None:
    """The eigenvalue a plot selection names: ``customdata[0]`` of its first point (None when empty)."""
    for point in (selection or {}).get("points", []):
        cd = point.get("customdata")
        if isinstance(cd, dict):          # a typed-array row arrives as {"0": ..., "1": ...}
            cd = [cd[k] for k in sorted(cd, key=int)] if all(str(k).isdigit() for k in cd) else None
        if isinstance(cd, (list, tuple)) and cd:
            return int(round(float(cd[0])))
        if isinstance(cd, (int, float)):
            return int(round(float(cd)))
    return None


# --------------------------------------------------------------------------- Train page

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
    # the top margin keeps the subplot titles below Plotly's toolbar, which sits in the top right corner
    fig.update_layout(height=height, margin={"l": 50, "r": 10, "t": 80, "b": 40}, uirevision=uirevision,
                      legend={"orientation": "h", "y": -0.25})
    return fig


def _trail_xy(trail: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Snapshots ``(S, n)`` as one line per eigenvalue, joined by NaN gaps: flat x and y."""
    gap = np.full((1, trail.shape[1]), np.nan + 0j)
    flat = np.concatenate([trail, gap], axis=0).T.reshape(-1)
    return flat.real, flat.imag


def live_eigen_figure(lam_init: np.ndarray | None, lam: np.ndarray | None, trail: np.ndarray | None, *,
                      step: int = 0, config: dict | None = None, height: int = 420,
                      uirevision: str = "train-eigs") -> go.Figure:
    """The eigenvalues during training: initial (open), paths through the snapshots, latest (filled)."""
    pts = [a for a in (lam_init, lam, trail) if a is not None]
    fig = _plane(np.concatenate([np.ravel(a) for a in pts]) if pts else np.zeros(0), config=config,
                 title=f"Eigenvalues at step {step}", height=height, uirevision=uirevision)
    if trail is not None and len(trail) > 1:
        tx, ty = _trail_xy(trail)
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


# --------------------------------------------------------------------------- Learned eigenvalues page

def eigen_movement_figure(rows: dict, lam_init: np.ndarray, *, config: dict | None = None,
                          selected: int | None = None, title: str | None = None, height: int = 560,
                          uirevision: str = "eigen-movement") -> go.Figure:
    """Initial against learned eigenvalues with an arrow from each initial one to where it went.

    Both traces carry the eigenvalue's index in ``customdata[0]`` (:func:`selected_index` reads a
    selection back); ``selected`` is drawn with a red ring and a red arrow.
    """
    lam = rows["re"] + 1j * rows["im"]
    fig = _plane(np.concatenate([lam, lam_init]), config=config, title=title, height=height, uirevision=uirevision)
    n = lam.shape[0]
    init_cd = np.stack([np.arange(n, dtype=np.float64), np.abs(lam_init), np.degrees(np.angle(lam_init)),
                        np.angle(lam_init) / math.pi], axis=-1)
    fig.add_trace(go.Scatter(
        x=lam_init.real, y=lam_init.imag, mode="markers", name="initial λ",
        marker={"symbol": "circle-open", "size": 9, "color": INITIAL, "line": {"width": 1.5}}, customdata=init_cd,
        hovertemplate="initial λ%{customdata[0]} = %{x:.4f} %{y:+.4f}i<br>|λ| = %{customdata[1]:.4f}<br>"
                      "phase = %{customdata[2]:.2f}° = %{customdata[3]:.4f} π<extra>initial</extra>"))
    fig.add_trace(go.Scatter(
        x=rows["re"], y=rows["im"], mode="markers", name="learned λ",
        marker={"size": 9, "color": COLORS[0], "line": {"width": 1, "color": "white"}},
        customdata=eigen_rows_customdata(rows),
        hovertemplate="λ%{customdata[0]} = %{x:.4f} %{y:+.4f}i<br>" + eigen_hover(1)
                      + "<br>moved |Δλ| = %{customdata[6]:.4f}<extra>learned</extra>"))
    if selected is not None and 0 <= selected < n:
        fig.add_trace(go.Scatter(
            x=[lam_init[selected].real, lam[selected].real], y=[lam_init[selected].imag, lam[selected].imag],
            mode="markers", name=f"selected: λ{selected}", hoverinfo="skip",
            marker={"size": 18, "symbol": "circle-open", "color": SELECTED, "line": {"width": 2.5}}))
    fig.update_layout(annotations=[
        {"x": float(lam[i].real), "y": float(lam[i].imag), "ax": float(lam_init[i].real),
         "ay": float(lam_init[i].imag), "xref": "x", "yref": "y", "axref": "x", "ayref": "y", "text": "",
         "showarrow": True, "arrowhead": 2, "arrowsize": 1, "arrowwidth": 2.2 if i == selected else 1.1,
         "arrowcolor": SELECTED if i == selected else "rgba(60, 60, 60, 0.55)", "standoff": 4}
        for i in range(n) if abs(lam[i] - lam_init[i]) > 1e-9], clickmode="event+select", dragmode="pan")
    return fig


def snapshot_figure(steps: np.ndarray, lam_s: np.ndarray, lam_init: np.ndarray, *, config: dict | None = None,
                    frame_ms: int = 150, height: int = 520) -> go.Figure:
    """The eigenvalues at every (thinned) training snapshot: a slider over the steps and Play."""
    S = len(steps)
    fig = _plane(np.concatenate([lam_s.reshape(-1), lam_init]), config=config, title="Eigenvalues during training",
                 height=height, uirevision="eigen-snapshots")
    fig.add_trace(go.Scatter(x=lam_init.real, y=lam_init.imag, mode="markers", name="initial λ",
                             marker={"symbol": "circle-open", "size": 8, "color": INITIAL}, hoverinfo="skip"))
    tx, ty = _trail_xy(lam_s)
    fig.add_trace(go.Scatter(x=tx, y=ty, mode="lines", name="paths", hoverinfo="skip",
                             line={"color": "rgba(99, 110, 250, 0.3)", "width": 1}))
    idx = np.arange(lam_s.shape[1])
    fig.add_trace(go.Scatter(x=lam_s[-1].real, y=lam_s[-1].imag, mode="markers", name="λ at the snapshot",
                             marker={"size": 9, "color": COLORS[0]}, customdata=idx,
                             hovertemplate="λ%{customdata} = %{x:.4f} %{y:+.4f}i<extra></extra>"))
    moving = len(fig.data) - 1
    fig.frames = [go.Frame(data=[go.Scatter(x=lam_s[k].real, y=lam_s[k].imag)], traces=[moving], name=str(k))
                  for k in range(S)]
    anim = {"mode": "immediate", "frame": {"duration": 0, "redraw": False}, "transition": {"duration": 0}}
    fig.update_layout(
        margin={"l": 40, "r": 10, "t": 50, "b": 10}, legend={"orientation": "h", "y": 1.0, "yanchor": "bottom",
                                                           "x": 1.0, "xanchor": "right"},
        updatemenus=play_buttons(frame_ms, y=-0.1),
        sliders=[{"active": S - 1, "x": 0.2, "len": 0.8, "y": -0.1, "yanchor": "top", "pad": {"t": 0},
                  "currentvalue": {"prefix": "training step ", "visible": True, "xanchor": "left"},
                  "font": {"color": "rgba(0,0,0,0)"}, "ticklen": 2,
                  "steps": [{"label": str(int(s)), "method": "animate", "args": [[str(k)], anim]}
                            for k, s in enumerate(steps)]}])
    return fig


def before_after_histogram(before: np.ndarray, after: np.ndarray, low: float, high: float, *, title: str,
                           x_title: str, height: int = 300) -> go.Figure:
    """Two histograms side by side on the same bins: at initialisation and after training; the prior's
    range ``[low, high]`` dashed."""
    both = np.concatenate([before, after])
    lo, hi = min(low, float(both.min())), max(high, float(both.max()))
    bins = int(np.clip(round(math.sqrt(len(before))) * 2, 8, 40))
    size = (hi - lo) / bins if hi > lo else 1.0
    fig = go.Figure()
    for data, name, color in ((before, "initial", INITIAL), (after, "learned", COLORS[0])):
        fig.add_trace(go.Histogram(x=data, name=name, xbins={"start": lo, "end": hi + size * 1e-6, "size": size},
                                   marker={"color": color, "opacity": 0.85},
                                   hovertemplate=f"{name}<br>%{{x}}: %{{y}} eigenvalues<extra></extra>"))
    for x in (low, high):
        fig.add_vline(x=x, line={"color": COLORS[1], "dash": "dash", "width": 1.5})
    fig.update_layout(title=title, height=height, barmode="group", bargap=0.08, xaxis_title=x_title,
                      yaxis_title="eigenvalues", margin={"l": 40, "r": 10, "t": 50, "b": 40},
                      legend={"orientation": "h", "y": -0.3})
    return fig


def eigen_run_table(rows: dict, targets: Sequence[str]) -> pd.DataFrame:
    """One row per eigenvalue of a run: |λ|, phase, τ, period, movement and its share in each target."""
    n = len(rows["index"])
    df = pd.DataFrame({
        "λ": [f"λ{i}" for i in rows["index"]],
        "conjugate of": [f"λ{p}" if i >= n // 2 else "" for i, p in zip(rows["index"], rows["pair"])],
        "|λ|": rows["magnitude"], "phase (°)": rows["phase_deg"], "phase (π)": rows["phase_pi"],
        "τ (s)": rows["tau_s"], "period (s)": rows["period_s"], "moved |Δλ|": rows["moved"],
        "Δ|λ|": rows["d_magnitude"], "Δphase (π)": rows["d_phase_pi"]})
    for t in targets:
        if f"share_{t}" in rows:
            df[f"share {t} (%)"] = 100.0 * rows[f"share_{t}"]
    return df


def eigen_run_table_config(targets: Sequence[str]) -> dict:
    num = st.column_config.NumberColumn
    cfg = {"λ": st.column_config.TextColumn(pinned=True, width="small"),    # stays in view while scrolling right
           "|λ|": num(format="%.4f"), "phase (°)": num(format="%.2f"), "phase (π)": num(format="%.4f"),
           "τ (s)": num(format="%.4g", help="time constant -dt / ln|λ|"),
           "period (s)": num(format="%.4g", help="2π dt / θ"),
           "moved |Δλ|": num(format="%.4f", help="distance from the initial eigenvalue"),
           "Δ|λ|": num(format="%+.4f"), "Δphase (π)": num(format="%+.4f")}
    for t in targets:
        cfg[f"share {t} (%)"] = num(format="%.1f", help=f"|C[n, {t}]| × rms|x_n| over the profile, as a share "
                                                        f"of the sum over the states")
    return cfg


def highlight_row(df: pd.DataFrame, row: int | None):
    """A Styler that paints row ``row`` (the selected eigenvalue); the frame itself when none is."""
    if row is None or not (0 <= row < len(df)):
        return df
    color = "background-color: rgba(214, 39, 40, 0.18)"
    return df.style.apply(lambda r: [color if r.name == row else ""] * len(r), axis=1)


def contribution_figure(hours: np.ndarray, contrib_K: np.ndarray, targets: Sequence[str], *, title: str,
                        max_points: int = 3000, height: int = 420) -> go.Figure:
    """One mode's term ``Re(C[n, k] x_n(t))`` in each temperature (K), over a profile: ``contrib_K (T, 4)``."""
    idx = thin_index(len(hours), max_points)
    fig = make_subplots(rows=1, cols=len(targets), subplot_titles=[TARGET_TITLES.get(t, t) for t in targets],
                        shared_yaxes=True, horizontal_spacing=0.03)
    for k, t in enumerate(targets, start=1):
        fig.add_trace(go.Scatter(x=hours[idx], y=contrib_K[idx, k - 1], mode="lines", name=t, showlegend=False,
                                 line={"color": COLORS[k - 1], "width": 1.5},
                                 hovertemplate="%{x:.2f} h<br>%{y:.3f} K<extra>" + t + "</extra>"), row=1, col=k)
        fig.update_xaxes(title_text="time (h)", row=1, col=k)
    fig.update_yaxes(title_text="contribution (K)", row=1, col=1)
    fig.update_layout(title=title, height=height, margin={"l": 50, "r": 10, "t": 70, "b": 40},
                      uirevision="contribution")
    return fig


# --------------------------------------------------------------------------- Predictions page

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


def metrics_table(metrics: dict, targets: Sequence[str], baselines: dict | None = None) -> pd.DataFrame:
    """Per-target RMSE (K), MSE (K²) and l_inf (K) of :func:`report.profile_metrics`, plus all targets;
    ``baselines`` (name -> metrics on the same steps) add a "<name> RMSE (K)" column each."""
    base = baselines or {}
    rows = [{"target": t, "RMSE (K)": metrics["per_target"][t]["rmse_K"], "MSE (K²)": metrics["per_target"][t]["mse_K2"],
             "l_inf (K)": metrics["per_target"][t]["linf_K"],
             **{f"{n} RMSE (K)": b["per_target"][t]["rmse_K"] for n, b in base.items()}} for t in targets]
    rows.append({"target": "all four", "RMSE (K)": metrics["test_rmse_K"], "MSE (K²)": metrics["test_mse_K2"],
                 "l_inf (K)": metrics["test_linf_K"], **{f"{n} RMSE (K)": b["test_rmse_K"] for n, b in base.items()}})
    return pd.DataFrame(rows)


def table_iii_frame(references) -> pd.DataFrame:
    """The paper's Table III (``report.TABLE_III``), with complexNDM's ± as printed."""
    def pm(v, sd, fmt):
        return f"{v:{fmt}} ± {sd:{fmt}}" if sd is not None else f"{v:{fmt}}"
    return pd.DataFrame([{"method": r.method, "RMSE (K)": pm(r.rmse_K, r.rmse_sd, ".2f"),
                          "MSE (K²)": pm(r.mse_K2, r.mse_sd, ".2f"), "l_inf (K)": pm(r.linf_K, r.linf_sd, ".2f"),
                          "parameters": r.params} for r in references])


# --------------------------------------------------------------------------- speed and the paper's experiments
# (Speed and Paper pages; inputs are the results objects of complexndm_core.benchmark and .sweeps)

def speed_figure(results: dict | None, *, paper: bool = True, height: int = 480) -> go.Figure:
    """Step time against estimation length, one line per recurrence mode (log-log axes), of a
    ``complexndm bench`` results object, with the paper's A800 points (Fig. 10) as labelled open
    markers when ``paper``; the paper's points alone when ``results`` is ``None``."""
    results = results or {"results": [], "batch_size": 1024}
    dev = results.get("device", {}).get("name", "?")
    fig = go.Figure()
    dashes = {"serial": "solid", "parallel": "dash"}
    colours = {"serial": "#EF553B", "parallel": "#636EFA", "fused": "#00CC96"}
    by_mode: dict[str, list[dict]] = {}
    for r in results.get("results", []):
        by_mode.setdefault(r["mode"], []).append(r)
    for mode, recs in sorted(by_mode.items()):
        recs = sorted(recs, key=lambda r: r["length"])
        fig.add_trace(go.Scatter(
            x=[r["length"] for r in recs], y=[r["step_ms"] for r in recs], mode="lines+markers",
            name=f"{mode} ({dev})", line={"dash": dashes.get(mode, "dot"), "color": colours.get(mode)},
            customdata=[[r["compile_s"], r.get("forward_ms", math.nan)] for r in recs],
            hovertemplate="L = %{x}<br>step %{y:.1f} ms<br>forward %{customdata[1]:.1f} ms"
                          "<br>compile %{customdata[0]:.1f} s<extra>" + mode + "</extra>"))
    if paper:
        pts = PAPER_A800["step_ms"]
        for mode in ("serial", "parallel"):
            xs = sorted(pts)
            fig.add_trace(go.Scatter(
                x=xs, y=[pts[x][mode] for x in xs], mode="markers+text", name=f"{mode} (paper, A800)",
                marker={"symbol": "circle-open" if mode == "serial" else "diamond-open", "size": 11,
                        "color": colours[mode], "line": {"width": 2}},
                text=[f"A800 {mode} {pts[x][mode]:g} ms" for x in xs],
                textposition="top center" if mode == "serial" else "bottom center",
                hovertemplate="paper, A800<br>L = %{x}<br>%{y} ms<extra>" + mode + "</extra>"))
    ys = [y for tr in fig.data for y in tr.y if y and y > 0]
    fig.update_xaxes(type="log", title="estimation length L", tickvals=list(LENGTHS))
    fig.update_yaxes(type="log", title="training step (ms, median)",
                     range=[math.log10(min(ys) / 1.8), math.log10(max(ys) * 1.8)] if ys else None)
    fig.update_layout(title=f"Training step against estimation length, batch {results.get('batch_size')}",
                      legend={"orientation": "h", "y": -0.2}, height=height, margin={"t": 60}, uirevision="speed")
    return fig


def speed_table(results: dict) -> pd.DataFrame:
    """One row per (length, mode): step, forward and compile times, memory, FLOP/s against the matmul rate."""
    rows = []
    for r in sorted(results.get("results", []), key=lambda r: (r["length"], r["mode"])):
        mem = r.get("memory", {})
        rows.append({"L": r["length"], "mode": r["mode"], "step (ms)": r["step_ms"],
                     "forward (ms)": r.get("forward_ms"), "compile (s)": r["compile_s"],
                     "XLA memory (MB)": mem.get("xla_bytes", 0) / 2 ** 20,
                     "GFLOP/s": r.get("gflops_achieved"), "of matmul rate": r.get("matmul_fraction"),
                     "auto picks": r.get("auto_picks")})
    return pd.DataFrame(rows)


def multi_figure(multi: dict, *, height: int = 360) -> go.Figure:
    """Step time of K models trained together (``complexndm bench --multi``) against K single-model
    steps, with the issue's target (8 models at most 4 x one model) as a marker."""
    rows = sorted(multi["rows"], key=lambda r: r["k"])
    ks = [r["k"] for r in rows]
    how = [multi_row_label(r) for r in rows]
    fig = go.Figure()
    fig.add_scatter(x=ks, y=[r["k_models_ms"] for r in rows], mode="lines+markers", name="K models in one step",
                    customdata=np.array([[r["ratio_to_one"], h] for r, h in zip(rows, how)], dtype=object),
                    hovertemplate="K = %{x}: %{y:.0f} ms = %{customdata[0]:.2f} × one model (%{customdata[1]})"
                                  "<extra></extra>")
    fig.add_scatter(x=ks, y=[r["k_singles_ms"] for r in rows], mode="lines+markers", name="K single-model steps",
                    line={"dash": "dash"}, hovertemplate="K = %{x}: %{y:.0f} ms<extra></extra>")
    fig.add_scatter(x=[8], y=[4 * multi["single_ms"]], mode="markers", name="target: 8 models ≤ 4 × one",
                    marker={"symbol": "line-ew-open", "size": 18, "line": {"width": 3}},
                    hovertemplate="target at K = 8: %{y:.0f} ms<extra></extra>")
    fig.update_layout(height=height, uirevision="speed-multi", xaxis_title="models K", yaxis_title="ms per step",
                      title=f"K models at L = {multi['length']}, batch {multi['batch_size']} ({multi['mode']})",
                      legend={"orientation": "h", "y": -0.25})
    fig.update_xaxes(tickvals=ks)
    return fig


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


def _claim_effect(row: dict) -> str:
    """A claim's effect size and interval in words (``row`` from ``sweeps.table2_claims`` /
    ``sweeps.smooth_q_claims``)."""
    r = row["result"]
    if not r:
        return "too few finished models to test"
    lo, hi = r["ci95"]
    if row["family"] == "variance":
        return (f"variance of Q = 0 is {r['effect']:.2f}x that of Q = 0.1 (95 % CI {lo:.2f} to {hi:.2f}); "
                f"{r['n']} seed pairs")
    if row["family"] == "mean":
        return (f"test MSE, Q = 0 minus Q = 0.1: {r['effect']:+.2f} K² (95 % CI {lo:+.2f} to {hi:+.2f} K²); "
                f"Q = 0.1 lower in {r['better_pairs']} of {r['n']} seed pairs")
    return (f"mean test RMSE, second minus first: {r['effect']:+.2f} K (95 % CI {lo:+.2f} to {hi:+.2f} K); "
            f"P(a model of the first is better) = {r['prob_superiority']:.2f}; {r['n'][0]} + {r['n'][1]} seeds")


def claim_rows(rows: list[dict]) -> pd.DataFrame:
    """The paper's claims, each with its test's reading ("holds (p = ...)", "not significant",
    "reversed"), its effect in words, the test and the Benjamini-Hochberg adjusted p over the table."""
    return pd.DataFrame([{"paper's claim": r["claim"], "on the bench": r["reading"], "effect": _claim_effect(r),
                          "test": (r["result"] or {}).get("test", "–"),
                          "p (BH-adjusted)": "–" if r.get("p_bh") is None else f"{r['p_bh']:.2g}"} for r in rows])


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


# --------------------------------------------------------------------------- Compare runs page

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
    fig.update_layout(height=height, margin={"l": 50, "r": 10, "t": 60, "b": 40}, uirevision="compare-curves",
                      legend={"orientation": "h", "y": -0.2})
    return fig


def compare_eigen_figure(records, *, cols: int = 4, height: int = 300) -> go.Figure:
    """Small multiples of the complex plane, one per run, on the same axes (fitted to every run's
    initial and learned eigenvalues): each run's initial ring and wedge, initial eigenvalues (open)
    and learned ones (filled)."""
    k = len(records)
    cols = min(cols, k)
    n_rows = math.ceil(k / cols)
    fig = make_subplots(rows=n_rows, cols=cols, subplot_titles=[r.name for r in records],
                        horizontal_spacing=0.05, vertical_spacing=0.15 / n_rows)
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
    _hide_unused_axes(fig, k, n_rows * cols)
    fig.update_layout(height=height * n_rows + 60, margin={"l": 40, "r": 10, "t": 40, "b": 40},
                      uirevision="compare-eigs", legend={"orientation": "h", "y": -0.08})
    return fig


# --------------------------------------------------------------------------- Train a grid page

def grid_live_curves(loss_step: np.ndarray | None, loss: np.ndarray | None, val: np.ndarray | None,
                     labels: Sequence[str], *, height: int = 340) -> go.Figure:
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
    fig.update_layout(height=height, margin={"l": 50, "r": 10, "t": 60, "b": 40}, uirevision="grid-live",
                      legend={"orientation": "h", "y": -0.22})
    return fig


# --------------------------------------------------------------------------- Speed page

def time_ticks(low_ms: float, high_ms: float) -> tuple[list[float], list[str]]:
    """Ticks for a log axis of milliseconds: 1, 2, 5 per decade over ``[low_ms, high_ms]``, labelled
    with their unit (``"500 ms"``, ``"2 s"``, ``"1 min"``)."""
    if not (low_ms > 0 and high_ms >= low_ms):
        return [], []
    vals = [m * 10.0 ** e for e in range(math.floor(math.log10(low_ms)), math.ceil(math.log10(high_ms)) + 1)
            for m in (1, 2, 5)]
    vals = [v for v in vals if low_ms <= v <= high_ms]

    def label(v: float) -> str:
        if v >= 60_000:
            return f"{v / 60_000:g} min"
        if v >= 1000:
            return f"{v / 1000:g} s"
        return f"{v:g} ms"

    return vals, [label(v) for v in vals]


def readable_time_axis(fig: go.Figure) -> go.Figure:
    """Give a figure's log y axis of milliseconds the ticks of :func:`time_ticks` (over its range,
    or its data when it has none)."""
    rng = fig.layout.yaxis.range
    if rng:
        low, high = 10 ** rng[0], 10 ** rng[1]
    else:
        ys = [y for tr in fig.data for y in (tr.y or ()) if y and y > 0]
        low, high = (min(ys), max(ys)) if ys else (1.0, 1.0)
    vals, text = time_ticks(low, high)
    fig.update_yaxes(tickvals=vals, ticktext=text, title="training step (median)")
    return fig
