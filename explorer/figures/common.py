"""What every figure shares: the colours, the eigenvalue hover, the Play buttons, the toolbar's export
settings and the hiding of empty subplots.

Eigenvalue hovers show ``|lambda|``, the phase in degrees and in units of pi, the time constant
``tau = -dt / ln|lambda|`` and the period ``2 pi dt / theta`` in seconds (paper sections III-B/C).
Inputs are the numpy columns of :func:`complexndm_core.readouts.analysis.describe_eigenvalues`.
"""
from __future__ import annotations

import math

import numpy as np
import plotly.graph_objects as go
from plotly.colors import qualitative

COLORS = qualitative.Plotly            # one colour per setting or state
RING_FILL = "rgba(99, 110, 250, 0.10)"  # the phase wedge inside the ring
GUIDE = "rgba(120, 120, 120, 0.8)"     # unit circle
SLIDE_EXPORT = {"format": "png", "width": 1600, "height": 900, "scale": 2, "filename": "complexndm-figure"}
EXPORT_FORMATS = ("png", "svg")        # what the toolbar's camera can save, in the browser (no kaleido)


def chart_config(fmt: str = EXPORT_FORMATS[0]) -> dict:
    """``st.plotly_chart(config=...)`` of every chart: the toolbar's camera saves the chart laid out at
    1600 x 900 (16:9 slide size) as a PNG at scale 2 (3200 x 1800) or an SVG, as ``fmt`` says
    (``explorer.state.chart_config`` passes the sidebar's choice). Plotly.js draws both in the browser."""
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


def play_buttons(frame_ms: int, *, y: float) -> list[dict]:
    """Play / Pause buttons for a figure with animation frames (Plotly ``updatemenus``)."""
    pause = {"mode": "immediate", "frame": {"duration": 0, "redraw": False}, "transition": {"duration": 0}}
    play = {"frame": {"duration": frame_ms, "redraw": False}, "transition": {"duration": 0},
            "fromcurrent": True, "mode": "immediate"}
    return [{"type": "buttons", "direction": "left", "x": 0.0, "y": y, "xanchor": "left", "yanchor": "top",
             "showactive": False, "pad": {"t": 0, "r": 10},
             "buttons": [{"label": "▶ Play", "method": "animate", "args": [None, play]},
                         {"label": "❚❚ Pause", "method": "animate", "args": [[None], pause]}]}]


def hide_unused_axes(fig: go.Figure, used: int, cells: int) -> None:
    """Hide the axes of the empty subplots ``used + 1 .. cells`` of a wrapped grid."""
    for i in range(used + 1, cells + 1):
        fig.layout[f"xaxis{i}"].visible = False
        fig.layout[f"yaxis{i}"].visible = False


TARGET_TITLES = {"pm": "Permanent magnet", "stator_yoke": "Stator yoke", "stator_tooth": "Stator tooth",
                 "stator_winding": "Stator winding"}
MEASURED = "rgba(90, 90, 90, 0.9)"     # measured temperatures
BASELINE_COLORS = ("rgba(160, 120, 40, 0.8)", "rgba(60, 140, 90, 0.8)")   # persistence, linear
INITIAL = "rgba(130, 130, 130, 0.9)"   # eigenvalues at initialisation
SELECTED = "#d62728"                   # the selected eigenvalue


def row_spacing(gap_px: float, total_px: float, rows: int) -> float:
    """``make_subplots``' ``vertical_spacing`` (a fraction of the figure's plot height) that leaves
    ``gap_px`` pixels between rows, room for a row's x-axis labels and the next row's titles."""
    return 0.0 if rows < 2 else min(0.5 / (rows - 1), gap_px / max(total_px, 1.0))
