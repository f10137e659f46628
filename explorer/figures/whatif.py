"""Figures of the What if page: the four temperatures over a drive cycle with the limits, and the cycle."""
from __future__ import annotations

from typing import Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from complexndm_core.common.series import thin_index
from explorer.figures.common import BASELINE_COLORS, COLORS, MEASURED, TARGET_TITLES

STYLES = {   # estimator or reference -> line style
    "complexNDM": {"color": COLORS[0], "width": 2.0},
    "linear": {"color": BASELINE_COLORS[1], "width": 1.2, "dash": "dash"},
    "persistence": {"color": BASELINE_COLORS[0], "width": 1.0, "dash": "dot"},
    "bench": {"color": "rgba(40, 40, 40, 0.9)", "width": 1.6},
    "measured": {"color": MEASURED, "width": 1.4},
}
LIMIT = "rgba(214, 39, 40, 0.8)"
BAND = "rgba(99, 110, 250, 0.22)"          # the band the runs span
OUTSIDE = "rgba(120, 120, 120, 0.14)"      # where an input leaves the training range
CYCLE_INPUTS = (("motor_speed", "speed (rpm)"), ("torque", "torque (Nm)"), ("coolant", "coolant (°C)"),
                ("ambient", "ambient (°C)"))


def spans(time_s: np.ndarray, flags: np.ndarray, dt_s: float) -> list[tuple[float, float]]:
    """The stretches ``(start, end)`` in minutes where ``flags (T,)`` holds, each step ``dt_s`` long."""
    edges = np.diff(np.concatenate([[0], np.asarray(flags, np.int8), [0]]))
    t = np.asarray(time_s, np.float64)
    return [(t[a] / 60.0, (t[b - 1] + dt_s) / 60.0) for a, b in zip(np.flatnonzero(edges == 1),
                                                                    np.flatnonzero(edges == -1))]


def whatif_figure(time_s: np.ndarray, series: dict[str, np.ndarray], targets: Sequence[str], *,
                  limits: dict | None = None, band: tuple | None = None, outside: list | None = None,
                  title: str | None = None, height: int = 760, max_points: int = 4000) -> go.Figure:
    """The four temperatures (°C) over the cycle, one panel each: every series (name -> ``(T, 4)``,
    see :data:`STYLES`; with ``band`` the complexNDM line is the runs' median), the band ``(label,
    low (T, 4), high (T, 4))`` the runs span, shaded, a red line at each target's limit (``target ->
    °C`` or None), and the stretches ``outside`` (``(start, end)`` minutes, :func:`spans`) where an
    input leaves the training range, shaded grey."""
    idx = thin_index(len(time_s), max_points)
    minutes = np.asarray(time_s)[idx] / 60.0
    fig = make_subplots(rows=len(targets), cols=1, shared_xaxes=True, vertical_spacing=0.04,
                        subplot_titles=[TARGET_TITLES.get(t, t) for t in targets])
    for k, t in enumerate(targets, start=1):
        if band is not None:
            label, low, high = band
            fig.add_trace(go.Scatter(x=np.concatenate([minutes, minutes[::-1]]),
                                     y=np.concatenate([high[idx, k - 1], low[idx, k - 1][::-1]]), fill="toself",
                                     fillcolor=BAND, line={"width": 0}, name=label, legendgroup="band",
                                     showlegend=k == 1, hoverinfo="skip"), row=k, col=1)
        for name, y in series.items():
            fig.add_trace(go.Scatter(x=minutes, y=y[idx, k - 1], mode="lines", name=name, legendgroup=name,
                                     showlegend=k == 1, line=STYLES.get(name, {}),
                                     hovertemplate="%{x:.1f} min<br>" + name + " %{y:.1f} °C<extra>" + t
                                                   + "</extra>"), row=k, col=1)
        limit = (limits or {}).get(t)
        if limit is not None:
            fig.add_hline(y=float(limit), line={"color": LIMIT, "width": 1, "dash": "dash"}, row=k, col=1,
                          annotation_text=f"limit {float(limit):g} °C", annotation_position="top left")
        for a, b in outside or ():
            fig.add_vrect(x0=a, x1=b, fillcolor=OUTSIDE, line_width=0, row=k, col=1)
        fig.update_yaxes(title_text="°C", row=k, col=1)
    fig.update_xaxes(title_text="time (min)", row=len(targets), col=1)
    fig.update_layout(title=title, height=height, margin={"l": 50, "r": 10, "t": 70, "b": 40}, uirevision="whatif",
                      legend={"orientation": "h", "y": 1.06, "x": 1, "xanchor": "right"})
    return fig


def cycle_figure(time_s: np.ndarray, inputs: dict[str, np.ndarray], ranges: dict | None = None, *,
                 outside: list | None = None, height: int = 420, max_points: int = 4000) -> go.Figure:
    """The cycle's speed, torque, coolant and ambient over time, each with the training profiles'
    range (``column -> (low, high)``) shaded, and the stretches ``outside`` (:func:`spans`) where an
    input leaves it in grey."""
    idx = thin_index(len(time_s), max_points)
    minutes = np.asarray(time_s)[idx] / 60.0
    fig = make_subplots(rows=len(CYCLE_INPUTS), cols=1, shared_xaxes=True, vertical_spacing=0.05)
    for k, (col, label) in enumerate(CYCLE_INPUTS, start=1):
        if ranges and col in ranges:
            lo, hi = ranges[col]
            fig.add_hrect(y0=lo, y1=hi, fillcolor="rgba(99, 110, 250, 0.08)", line_width=0, row=k, col=1)
        fig.add_trace(go.Scatter(x=minutes, y=np.asarray(inputs[col])[idx], mode="lines", name=label,
                                 showlegend=False, line={"color": COLORS[k + 3], "width": 1.4},
                                 hovertemplate="%{x:.1f} min<br>%{y:.1f}<extra>" + label + "</extra>"), row=k, col=1)
        for a, b in outside or ():
            fig.add_vrect(x0=a, x1=b, fillcolor=OUTSIDE, line_width=0, row=k, col=1)
        fig.update_yaxes(title_text=label, row=k, col=1)
    fig.update_xaxes(title_text="time (min)", row=len(CYCLE_INPUTS), col=1)
    fig.update_layout(title="The cycle (blue: the training profiles' range; grey: outside it)", height=height,
                      margin={"l": 60, "r": 10, "t": 50, "b": 40}, uirevision="whatif-cycle")
    return fig
