"""Deploy page: a profile replayed through an exported observer, drawn as it comes."""
from __future__ import annotations

from typing import Sequence

import numpy as np
import plotly.graph_objects as go

from explorer.figures.predictions import predictions_figure


def replay_figure(step_s: float, estimates: np.ndarray, measured: np.ndarray, steps: int, targets: Sequence[str], *,
                  title: str | None = None, max_points: int = 2000) -> go.Figure:
    """The exported observer's estimates (°C, NaN where none yet) against the measured temperatures over
    the steps replayed so far (``steps``; the rest of the profile's time axis is kept, so the lines grow
    from left to right on fixed axes)."""
    hours = np.arange(len(measured)) * step_s / 3600.0
    shown = np.full_like(measured, np.nan)
    shown[:steps] = measured[:steps]
    fig = predictions_figure(hours, estimates, shown, targets, title=title, max_points=max_points, height=680)
    fig.update_xaxes(range=[0.0, float(hours[-1]) if len(hours) else 1.0])
    fig.update_layout(uirevision="deploy-replay")
    return fig
