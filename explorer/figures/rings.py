"""Rings page: the ring prior's sampled eigenvalues on the plane and the densities of |lambda|^2 and
the phase against their uniform targets (eq. 13-14)."""
from __future__ import annotations

import math

import numpy as np
import plotly.graph_objects as go

from explorer.figures.common import COLORS
from explorer.figures.plane import add_eigenvalues, complex_plane, fit_plane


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
