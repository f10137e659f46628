"""Figures of the What if page: the four temperatures over a drive cycle with the limits, and the cycle."""
from __future__ import annotations

from typing import Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.colors import qualitative
from plotly.subplots import make_subplots

TITLES = {"pm": "Permanent magnet", "stator_yoke": "Stator yoke", "stator_tooth": "Stator tooth",
          "stator_winding": "Stator winding"}
STYLES = {   # estimator or reference -> line style
    "complexNDM": {"color": qualitative.Plotly[0], "width": 2.0},
    "linear": {"color": "rgba(60, 140, 90, 0.9)", "width": 1.2, "dash": "dash"},
    "persistence": {"color": "rgba(160, 120, 40, 0.8)", "width": 1.0, "dash": "dot"},
    "bench": {"color": "rgba(40, 40, 40, 0.9)", "width": 1.6},
    "measured": {"color": "rgba(120, 120, 120, 0.9)", "width": 1.4},
}
LIMIT = "rgba(214, 39, 40, 0.8)"
CYCLE_INPUTS = (("motor_speed", "speed (rpm)"), ("torque", "torque (Nm)"), ("coolant", "coolant (°C)"),
                ("ambient", "ambient (°C)"))


def whatif_figure(time_s: np.ndarray, series: dict[str, np.ndarray], targets: Sequence[str], *,
                  limits: dict | None = None, title: str | None = None, height: int = 760) -> go.Figure:
    """The four temperatures (°C) over the cycle, one panel each: every series (name -> ``(T, 4)``,
    see :data:`STYLES`) and a red line at each target's limit (``target -> °C`` or None)."""
    minutes = np.asarray(time_s) / 60.0
    fig = make_subplots(rows=len(targets), cols=1, shared_xaxes=True, vertical_spacing=0.04,
                        subplot_titles=[TITLES.get(t, t) for t in targets])
    for k, t in enumerate(targets, start=1):
        for name, y in series.items():
            fig.add_trace(go.Scatter(x=minutes, y=y[:, k - 1], mode="lines", name=name, legendgroup=name,
                                     showlegend=k == 1, line=STYLES.get(name, {}),
                                     hovertemplate="%{x:.1f} min<br>" + name + " %{y:.1f} °C<extra>" + t
                                                   + "</extra>"), row=k, col=1)
        limit = (limits or {}).get(t)
        if limit is not None:
            fig.add_hline(y=float(limit), line={"color": LIMIT, "width": 1, "dash": "dash"}, row=k, col=1,
                          annotation_text=f"limit {float(limit):g} °C", annotation_position="top left")
        fig.update_yaxes(title_text="°C", row=k, col=1)
    fig.update_xaxes(title_text="time (min)", row=len(targets), col=1)
    fig.update_layout(title=title, height=height, margin={"l": 50, "r": 10, "t": 70, "b": 40}, uirevision="whatif",
                      legend={"orientation": "h", "y": 1.06, "x": 1, "xanchor": "right"})
    return fig


def cycle_figure(time_s: np.ndarray, inputs: dict[str, np.ndarray], ranges: dict | None = None, *,
                 height: int = 420) -> go.Figure:
    """The cycle's speed, torque, coolant and ambient over time, each with the training profiles'
    range (``column -> (low, high)``) shaded."""
    minutes = np.asarray(time_s) / 60.0
    fig = make_subplots(rows=len(CYCLE_INPUTS), cols=1, shared_xaxes=True, vertical_spacing=0.05)
    for k, (col, label) in enumerate(CYCLE_INPUTS, start=1):
        if ranges and col in ranges:
            lo, hi = ranges[col]
            fig.add_hrect(y0=lo, y1=hi, fillcolor="rgba(99, 110, 250, 0.08)", line_width=0, row=k, col=1)
        fig.add_trace(go.Scatter(x=minutes, y=inputs[col], mode="lines", name=label, showlegend=False,
                                 line={"color": qualitative.Plotly[k + 3], "width": 1.4},
                                 hovertemplate="%{x:.1f} min<br>%{y:.1f}<extra>" + label + "</extra>"), row=k, col=1)
        fig.update_yaxes(title_text=label, row=k, col=1)
    fig.update_xaxes(title_text="time (min)", row=len(CYCLE_INPUTS), col=1)
    fig.update_layout(title="The cycle (shaded: the training profiles' range)", height=height,
                      margin={"l": 60, "r": 10, "t": 50, "b": 40}, uirevision="whatif-cycle")
    return fig
