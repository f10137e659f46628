"""complexNDM logged into a Rerun stream: hidden-state trajectories over a profile, training logs,
and the blueprints that lay them out.

What a profile recording holds (one row per model step, ``dt_s`` = 4 s by default):

  states/x{n}/re, /im, /abs         Re, Im and |x_n(t)| of hidden state n (``rr.Scalars``)
  states/plane/x{n}                 x_n(t) as a point (Re, Im) on the complex plane (``rr.Points2D``);
                                    the blueprint's plane view shows the last ``trail_steps`` of them
  states/plane/x{n}/path            the whole trajectory as one static ``rr.LineStrips2D``
  temperatures/{target}/estimate    the model's estimate, °C
  temperatures/{target}/measured    the measurement, °C (every step, the first P included)
  inputs/{column}                   the 10 inputs (normalised, or physical units)
  model/eigenvalues, model/unit_circle, info    static: lambda_n, |z| = 1, a short description

over two timelines: ``step`` (sequence, model steps) and ``time`` (duration, ``step * dt_s``).
States and estimates exist from step ``P`` on (the first ``P`` measurements start the first window).

A training log (:func:`log_training`, :class:`RerunTrainingLogger`) holds ``train/loss``,
``train/l_inf``, ``train/l_smth``, ``train/lr`` (every step), ``train/val_rmse_K`` (every epoch, at its
last step) and ``train/eigenvalues`` (``rr.Points2D``, every snapshot) over the ``step`` timeline of
training steps (``train_step`` when it shares a recording with a profile, whose ``step`` is a model
step) and an ``epoch`` timeline.

Everything goes through ``send_columns`` (``rr.TimeColumn``), styling is logged once as static, and
each recording carries an ``rrb.Blueprint`` with named views. Every function takes or makes an
explicit ``rr.RecordingStream``, never the global one, so Streamlit sessions do not collide.
"""
from __future__ import annotations

import colorsys
import math
import threading
import uuid
from typing import Mapping, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from complexndm_core.data.frames import INPUT_COLS, TARGET_COLS, to_celsius
from complexndm_core.model.config import Config
from complexndm_core.readouts.diagnostics import ProfileEstimate, eigenvalues_np
from complexndm_core.training.loop import Callback

APPLICATION_ID = "complexndm"
STEP = "step"                     # sequence timeline: model steps (profiles) or training steps (training)
TIME = "time"                     # duration timeline: step * dt_s
TRAIN_STEP = "train_step"         # training steps, when a training log shares a recording with a profile
EPOCH = "epoch"                   # sequence timeline of a training log
LOSS_KEYS = ("loss", "l_inf", "l_smth", "lr")
UNITS = {"ambient": "°C", "coolant": "°C", "u_d": "V", "u_q": "V", "motor_speed": "rpm", "torque": "Nm",
         "i_d": "A", "i_q": "A", "i_s": "A", "u_s": "V"}
TARGET_COLORS = {"pm": (230, 85, 13), "stator_yoke": (49, 130, 189), "stator_tooth": (49, 163, 84),
                 "stator_winding": (117, 107, 177)}


def new_stream(*, recording_id: str | None = None, application_id: str = APPLICATION_ID) -> rr.RecordingStream:
    """A fresh, explicit recording stream (never the global one), buffering until a sink is attached."""
    return rr.RecordingStream(application_id, recording_id=recording_id or uuid.uuid4().hex)


def palette(n: int, saturation: float = 0.7, value: float = 0.95) -> np.ndarray:
    """``n`` well-separated colours (golden-angle hues), uint8 ``(n, 3)``."""
    hues = (np.arange(n) * 0.618033988749895) % 1.0
    return np.asarray([[round(255 * c) for c in colorsys.hsv_to_rgb(h, saturation, value)] for h in hues], np.uint8)


def _time_columns(steps: np.ndarray, dt_s: float) -> list:
    return [rr.TimeColumn(STEP, sequence=steps), rr.TimeColumn(TIME, duration=steps.astype(np.float64) * dt_s)]


def unit_circle(n: int = 256) -> np.ndarray:
    """``n`` points of the unit circle, ``(n, 2)``, for drawing beside eigenvalues."""
    a = np.linspace(0.0, 2.0 * np.pi, n)
    return np.stack([np.cos(a), np.sin(a)], axis=1)


def log_profile(rec: rr.RecordingStream, estimate: ProfileEstimate, u: np.ndarray, *, config: Config,
                scales: Mapping[str, float], params: dict | None = None, profile_id: int | None = None,
                label: str = "", inputs: str = "normalised") -> None:
    """Log one profile's states, estimates, measurements and inputs into ``rec`` (entities: module doc).

    Columnar: one ``send_columns`` per entity, styling static. ``u`` is ``(T, n_inputs)`` normalised.
    """
    states = np.asarray(estimate.states)
    y_hat_c = np.asarray(to_celsius(np.asarray(estimate.y_hat, np.float64), scales))
    y_c = np.asarray(to_celsius(np.asarray(estimate.y, np.float64), scales))
    T, n_state = states.shape
    done = np.isfinite(states.real).all(axis=1) & np.isfinite(states.imag).all(axis=1) & np.isfinite(y_hat_c).all(axis=1)
    est_steps = np.flatnonzero(done).astype(np.int64)
    t_est, t_all = _time_columns(est_steps, config.dt_s), _time_columns(np.arange(T, dtype=np.int64), config.dt_s)
    colors = palette(n_state)
    _log_states(rec, states[est_steps], t_est, colors)
    _log_temperatures(rec, y_hat_c[est_steps], y_c, t_est, t_all)
    _log_inputs(rec, np.asarray(u, np.float64), scales, inputs == "physical", t_all)
    if params is not None:
        _log_eigenvalues(rec, params, colors)
    rmse = np.sqrt(np.mean((y_hat_c[est_steps] - y_c[est_steps]) ** 2, axis=0)) if len(est_steps) else np.full(4, np.nan)
    lines = [f"# complexNDM · {'profile ' + str(profile_id) if profile_id is not None else 'profile'}",
             f"{label}" if label else "",
             f"- {T} model steps of {config.dt_s:g} s ({T * config.dt_s / 3600:.2f} h); states and estimates from "
             f"step {int(est_steps[0]) if len(est_steps) else '-'} on ({len(est_steps)} steps)",
             f"- {n_state} complex hidden states; inputs {inputs}",
             "- RMSE over the estimated steps (K): " + ", ".join(f"{n} {v:.2f}" for n, v in zip(TARGET_COLS, rmse))]
    rec.log("info", rr.TextDocument("\n".join(s for s in lines if s), media_type=rr.MediaType.MARKDOWN), static=True)


def _log_states(rec: rr.RecordingStream, x: np.ndarray, t_est, colors) -> None:
    """The hidden states ``x (steps, n_state)`` as time series (re, im, abs) and on the complex plane."""
    re, im = np.real(x).astype(np.float64), np.imag(x).astype(np.float64)
    mag = np.abs(x.astype(np.complex128))
    for n in range(x.shape[1]):
        c = colors[n]
        base = f"states/x{n}"
        for part, values in (("re", re[:, n]), ("im", im[:, n]), ("abs", mag[:, n])):
            rec.log(f"{base}/{part}", rr.SeriesLines(colors=[c], names=[f"{part} x{n}"], widths=[1.0]), static=True)
            rec.send_columns(f"{base}/{part}", indexes=t_est, columns=rr.Scalars.columns(scalars=values), strict=True)
        xy = np.stack([re[:, n], im[:, n]], axis=1)
        plane = f"states/plane/x{n}"
        rec.log(plane, rr.Points2D.from_fields(colors=[c], radii=rr.Radius.ui_points(2.5)), static=True)
        rec.send_columns(plane, indexes=t_est, columns=rr.Points2D.columns(positions=xy), strict=True)
        if len(xy):
            rec.log(f"{plane}/path", rr.LineStrips2D([xy], colors=[(int(c[0]), int(c[1]), int(c[2]), 90)],
                                                     radii=rr.Radius.ui_points(0.5)), static=True)


def _log_temperatures(rec: rr.RecordingStream, y_hat_c: np.ndarray, y_c: np.ndarray, t_est, t_all) -> None:
    """The estimates ``y_hat_c`` (at the estimated steps) and the measurements ``y_c`` (every step), °C."""
    for k, name in enumerate(TARGET_COLS):
        c = TARGET_COLORS.get(name, (200, 200, 200))
        light = tuple(int(v + 0.55 * (255 - v)) for v in c)
        rec.log(f"temperatures/{name}/estimate", rr.SeriesLines(colors=[c], names=[f"{name} estimate"], widths=[2.0]),
                static=True)
        rec.send_columns(f"temperatures/{name}/estimate", indexes=t_est,
                         columns=rr.Scalars.columns(scalars=y_hat_c[:, k]), strict=True)
        rec.log(f"temperatures/{name}/measured", rr.SeriesLines(colors=[light], names=[f"{name} measured"],
                                                               widths=[1.0]), static=True)
        rec.send_columns(f"temperatures/{name}/measured", indexes=t_all,
                         columns=rr.Scalars.columns(scalars=y_c[:, k]), strict=True)


def _log_inputs(rec: rr.RecordingStream, u: np.ndarray, scales, physical: bool, t_all) -> None:
    """The inputs ``u (T, n_inputs)``, normalised or (``physical``) in their units."""
    for j, (name, c) in enumerate(zip(INPUT_COLS, palette(len(INPUT_COLS), 0.5, 0.85))):
        values = u[:, j] * (float(scales[name]) if physical else 1.0)
        unit = f" ({UNITS.get(name, '')})" if physical and UNITS.get(name) else ""
        rec.log(f"inputs/{name}", rr.SeriesLines(colors=[c], names=[name + unit], widths=[1.0]), static=True)
        rec.send_columns(f"inputs/{name}", indexes=t_all, columns=rr.Scalars.columns(scalars=values), strict=True)


def _log_eigenvalues(rec: rr.RecordingStream, params: dict, colors) -> None:
    """The model's eigenvalues on the complex plane with the unit circle."""
    lam = eigenvalues_np(params["v_log"], params["theta_log"])
    rec.log("model/unit_circle", rr.LineStrips2D([unit_circle()], colors=[(160, 160, 160)],
                                                 radii=rr.Radius.ui_points(0.5)), static=True)
    rec.log("model/eigenvalues", rr.Points2D(np.stack([lam.real, lam.imag], axis=1), colors=colors,
                                             radii=rr.Radius.ui_points(3.0),
                                             labels=[f"λ{n}" for n in range(len(lam))]), static=True)


def _log_training_statics(rec: rr.RecordingStream) -> None:
    for key, c in zip(LOSS_KEYS + ("val_rmse_K",), palette(5, 0.75, 0.9)):
        rec.log(f"train/{key}", rr.SeriesLines(colors=[c], names=[key], widths=[1.5]), static=True)
    rec.log("train/unit_circle", rr.LineStrips2D([unit_circle()], colors=[(160, 160, 160)],
                                                 radii=rr.Radius.ui_points(0.5)), static=True)
    rec.log("train/eigenvalues", rr.Points2D.from_fields(radii=rr.Radius.ui_points(3.0)), static=True)


def _send_steps(rec, records: Sequence[dict], timeline: str) -> None:
    """Step records ``{step, epoch, loss, l_inf, l_smth, lr}`` as one column per key."""
    if not records:
        return
    idx = [rr.TimeColumn(timeline, sequence=np.asarray([r["step"] for r in records], np.int64)),
           rr.TimeColumn(EPOCH, sequence=np.asarray([r.get("epoch", 0) for r in records], np.int64))]
    for key in LOSS_KEYS:
        values = np.asarray([r.get(key, math.nan) for r in records], np.float64)
        rec.send_columns(f"train/{key}", indexes=idx, columns=rr.Scalars.columns(scalars=values), strict=True)


def _send_epochs(rec, records: Sequence[dict], timeline: str) -> None:
    records = [r for r in records if "val_rmse_K" in r]
    if not records:
        return
    idx = [rr.TimeColumn(timeline, sequence=np.asarray([r["step"] for r in records], np.int64)),
           rr.TimeColumn(EPOCH, sequence=np.asarray([r["epoch"] for r in records], np.int64))]
    values = np.asarray([r["val_rmse_K"] for r in records], np.float64)
    rec.send_columns("train/val_rmse_K", indexes=idx, columns=rr.Scalars.columns(scalars=values), strict=True)


def _send_snapshots(rec, snapshots: Sequence[dict], timeline: str) -> None:
    if not snapshots:
        return
    lam = np.stack([eigenvalues_np(s["v_log"], s["theta_log"]) for s in snapshots])      # (S, n_state)
    S, n = lam.shape
    idx = [rr.TimeColumn(timeline, sequence=np.asarray([s["step"] for s in snapshots], np.int64)),
           rr.TimeColumn(EPOCH, sequence=np.asarray([s.get("epoch", 0) for s in snapshots], np.int64))]
    xy = np.stack([lam.real, lam.imag], axis=-1).reshape((S * n, 2))
    colors = np.tile(palette(n), (S, 1))
    cols = rr.Points2D.columns(positions=xy, colors=colors).partition(np.full(S, n))
    rec.send_columns("train/eigenvalues", indexes=idx, columns=cols, strict=True)


def log_training(rec: rr.RecordingStream, metrics: Sequence[dict], snapshots: Sequence[dict], *,
                 timeline: str = STEP) -> None:
    """Log a training log (metrics.jsonl and snapshots.jsonl records) into ``rec``, columnar."""
    _log_training_statics(rec)
    steps = [r for r in metrics if r.get("kind", "step") == "step" and "loss" in r]
    epochs = [r for r in metrics if r.get("kind") == "epoch"]
    _send_steps(rec, steps, timeline)
    _send_epochs(rec, epochs, timeline)
    _send_snapshots(rec, snapshots, timeline)


class RerunTrainingLogger(Callback):
    """A training callback that logs to a Rerun stream: losses and the learning rate every step,
    ``val_rmse_K`` every epoch, the eigenvalues (``rr.Points2D``) at every snapshot.

    Step records are buffered and sent ``flush_every`` at a time with ``send_columns`` (and at each
    epoch's end, each snapshot and the end of training). ``rec`` must be kept alive by the caller.
    Thread-safe: ``flush`` may be called from another thread than the training loop. Attach the
    stream's sink (e.g. ``serve_stream``) before making the logger: it logs its static styling at once.
    """

    def __init__(self, rec: rr.RecordingStream, *, timeline: str = STEP, flush_every: int = 50):
        if not (isinstance(flush_every, int) and flush_every > 0):
            raise ValueError(f"flush_every must be a positive integer (got {flush_every!r})")
        self.rec = rec
        self.timeline = timeline
        self.flush_every = flush_every
        self._steps: list[dict] = []
        self._lock = threading.Lock()
        _log_training_statics(rec)

    def on_step(self, record: dict) -> None:
        with self._lock:
            self._steps.append(dict(record))
            full = len(self._steps) >= self.flush_every
        if full:
            self.flush()

    def on_epoch(self, record: dict) -> None:
        self.flush()
        _send_epochs(self.rec, [record], self.timeline)

    def on_snapshot(self, snapshot: dict) -> None:
        self.flush()
        _send_snapshots(self.rec, [snapshot], self.timeline)

    def on_end(self, summary: dict) -> None:
        self.flush()
        keys = ("test_rmse_K", "test_linf_K", "steps", "epochs_done", "device", "mode", "wall_s")
        text = "\n".join(f"- {k}: {summary[k]:.4g}" if isinstance(summary.get(k), float) else f"- {k}: {summary.get(k)}"
                         for k in keys if k in summary)
        self.rec.log("train/summary", rr.TextDocument("# Training finished\n" + text,
                                                      media_type=rr.MediaType.MARKDOWN), static=True)
        self.rec.flush(timeout_sec=10.0)

    def flush(self) -> None:
        """Send the buffered step records now."""
        with self._lock:
            records, self._steps = self._steps, []
            _send_steps(self.rec, records, self.timeline)


def _time_panel(window: tuple[int, int] | None = None, state=None) -> rrb.TimePanel:
    """The time panel on the ``step`` timeline; with ``window`` (its first and last step) the panel's
    time selection is that window, and playing loops over it."""
    if window is None:
        return rrb.TimePanel(timeline=STEP, state=state)
    return rrb.TimePanel(timeline=STEP, state=state, loop_mode="selection",
                         time_selection=rrb.components.AbsoluteTimeRange(int(window[0]), int(window[1])))


def _series_range(window: tuple[int, int] | None):
    """What a time series view shows: the whole profile, or ``window``'s steps."""
    if window is None:
        return rrb.VisibleTimeRange(STEP, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())
    return rrb.VisibleTimeRange(STEP, start=rrb.TimeRangeBoundary.absolute(seq=int(window[0])),
                                end=rrb.TimeRangeBoundary.absolute(seq=int(window[1])))


def profile_blueprint(n_state: int, *, trail_steps: int = 200, training: bool = False,
                      eigenvalues: bool = True, window: tuple[int, int] | None = None) -> rrb.Blueprint:
    """Named views: the complex plane (trails of the last ``trail_steps``), the states' time series
    (|x|, Re, Im), the temperatures (estimate vs measured), the inputs; eigenvalues and training as tabs.
    With ``window`` (first and last step of one window) the time series show that window and the
    time panel selects it (:func:`_time_panel`)."""
    ranges = None if window is None else _series_range(window)
    trail = rrb.VisibleTimeRange(STEP, start=rrb.TimeRangeBoundary.cursor_relative(seq=-int(trail_steps)),
                                 end=rrb.TimeRangeBoundary.cursor_relative())
    plane = rrb.Spatial2DView(name="Complex plane: hidden states", origin="states/plane", time_ranges=trail)
    left = [plane]
    if eigenvalues:
        left.append(rrb.Spatial2DView(name="Eigenvalues", origin="model"))
    left.append(rrb.TextDocumentView(name="About", origin="info"))
    states = rrb.Tabs(*(rrb.TimeSeriesView(name=f"States: {title}", origin="states", time_ranges=ranges,
                                           contents=[f"states/x{n}/{part}" for n in range(n_state)])
                        for part, title in (("abs", "|x_n|"), ("re", "Re x_n"), ("im", "Im x_n"))))
    right = rrb.Vertical(rrb.TimeSeriesView(name="Temperatures (°C): estimate vs measured", origin="temperatures",
                                            time_ranges=ranges),
                         states,
                         rrb.TimeSeriesView(name="Inputs", origin="inputs", time_ranges=ranges),
                         row_shares=[3, 3, 2])
    main = rrb.Horizontal(rrb.Tabs(*left), right, column_shares=[2, 3], name="Profile")
    if training:
        main = rrb.Tabs(main, training_container(TRAIN_STEP))
    return rrb.Blueprint(main, _time_panel(window), collapse_panels=False)


def embedded_blueprint(n_state: int, *, trail_steps: int = 200, window: tuple[int, int] | None = None) -> rrb.Blueprint:
    """The compact layout of a viewer embedded in a page: three views (the complex plane with its
    trail, the temperatures with their legend (which line is the estimate, which the measurement, of
    which temperature), the states' |x_n| without one (16 lines that the colours already tell apart)),
    every time series showing the whole profile (not a window around the cursor); the time panel
    collapsed to its timeline bar. With ``window`` the series show that window's steps instead and the
    time panel selects it (:func:`_time_panel`)."""
    trail = rrb.VisibleTimeRange(STEP, start=rrb.TimeRangeBoundary.cursor_relative(seq=-int(trail_steps)),
                                 end=rrb.TimeRangeBoundary.cursor_relative())
    whole = _series_range(window)
    no_legend = rrb.PlotLegend(visible=False)
    legend = rrb.PlotLegend(visible=True, corner="LeftTop")      # the temperatures rise: clear of the lines early
    series = [rrb.TimeSeriesView(name="Temperatures (°C): estimate vs measured", origin="temperatures",
                                 plot_legend=legend, time_ranges=whole),
              rrb.TimeSeriesView(name="States |x_n|", origin="states", contents=[f"states/x{n}/abs" for n in range(n_state)],
                                 plot_legend=no_legend, time_ranges=whole)]
    main = rrb.Horizontal(rrb.Spatial2DView(name="Complex plane: hidden states", origin="states/plane",
                                            time_ranges=trail),
                          rrb.Vertical(*series), column_shares=[2, 3], name="Profile")
    return rrb.Blueprint(main, _time_panel(window, state="collapsed"), collapse_panels=True)


def training_container(timeline: str) -> rrb.Container:
    """The views of a training log (losses, validation RMSE, eigenvalues) on ``timeline``."""
    return rrb.Horizontal(
        rrb.Vertical(rrb.TimeSeriesView(name="Losses", origin="train",
                                        contents=["train/loss", "train/l_inf", "train/l_smth"]),
                     rrb.TimeSeriesView(name="Learning rate", origin="train", contents=["train/lr"]),
                     rrb.TimeSeriesView(name="Validation RMSE (K)", origin="train", contents=["train/val_rmse_K"])),
        rrb.Spatial2DView(name="Eigenvalues during training", origin="train",
                          contents=["train/eigenvalues", "train/unit_circle"]),
        name="Training")


def training_blueprint(timeline: str = STEP) -> rrb.Blueprint:
    """Named views of a training log: losses, learning rate, validation RMSE, eigenvalues."""
    return rrb.Blueprint(training_container(timeline), rrb.TimePanel(timeline=timeline))
