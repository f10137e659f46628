"""The figures of a ``complexndm bench`` results object (:mod:`complexndm_core.speed.benchmark`): step time
against estimation length beside the paper's A800 points (Fig. 10), on a log axis whose ticks carry
their unit, and K models in one step against K single-model steps.

The command writes the first beside ``bench.json``; the Speed page draws both. Plotly only: no app
code.
"""
from __future__ import annotations

import math

import numpy as np
import plotly.graph_objects as go

from complexndm_core.speed.benchmark import LENGTHS, PAPER_A800, multi_row_label


def speed_figure(results: dict | None, *, paper: bool = True, height: int = 480) -> go.Figure:
    """Step time against estimation length, one line per recurrence mode (log-log axes), of a
    ``complexndm bench`` results object, with the paper's A800 points (Fig. 10) as labelled open
    markers when ``paper``; the paper's points alone when ``results`` is ``None``. The time axis has
    the ticks of :func:`readable_time_axis`."""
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
    return readable_time_axis(fig)


def multi_figure(multi: dict, *, height: int = 360) -> go.Figure:
    """Step time of K models trained together (``complexndm bench --multi``) against K single-model
    steps, with the design target (8 models in at most 4 x one model's step) as a marker."""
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
