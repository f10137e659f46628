"""The complex plane: the unit circle, the ring and its phase wedge, eigenvalues as points, and
axes fitted to a set of points."""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import plotly.graph_objects as go

from explorer.figures.common import COLORS, GUIDE, RING_FILL, eigen_customdata, eigen_hover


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


def square_axes(fig: go.Figure, extents: Sequence[float], cols: int | None = None) -> None:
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
    square_axes(fig, [extent])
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


def fitted_plane(points: np.ndarray, *, config: dict | None, title: str | None, height: int, uirevision: str,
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


def trail_xy(trail: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Snapshots ``(S, n)`` as one line per eigenvalue, joined by NaN gaps: flat x and y."""
    gap = np.full((1, trail.shape[1]), np.nan + 0j)
    flat = np.concatenate([trail, gap], axis=0).T.reshape(-1)
    return flat.real, flat.imag
