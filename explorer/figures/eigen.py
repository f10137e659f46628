"""Learned eigenvalues page: initial against learned eigenvalues with arrows, the snapshots during
training, before/after histograms and one mode's contribution to each temperature."""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from complexndm_core.common.series import thin_index
from explorer.figures.common import COLORS, INITIAL, SELECTED, TARGET_TITLES, eigen_hover, play_buttons
from explorer.figures.plane import fitted_plane, trail_xy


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


def eigen_movement_figure(rows: dict, lam_init: np.ndarray, *, config: dict | None = None,
                          selected: int | None = None, title: str | None = None, height: int = 560,
                          uirevision: str = "eigen-movement") -> go.Figure:
    """Initial against learned eigenvalues with an arrow from each initial one to where it went.

    Both traces carry the eigenvalue's index in ``customdata[0]`` (:func:`selected_index` reads a
    selection back); ``selected`` is drawn with a red ring and a red arrow.
    """
    lam = rows["re"] + 1j * rows["im"]
    fig = fitted_plane(np.concatenate([lam, lam_init]), config=config, title=title, height=height, uirevision=uirevision)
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
    fig = fitted_plane(np.concatenate([lam_s.reshape(-1), lam_init]), config=config, title="Eigenvalues during training",
                 height=height, uirevision="eigen-snapshots")
    fig.add_trace(go.Scatter(x=lam_init.real, y=lam_init.imag, mode="markers", name="initial λ",
                             marker={"symbol": "circle-open", "size": 8, "color": INITIAL}, hoverinfo="skip"))
    tx, ty = trail_xy(lam_s)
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
