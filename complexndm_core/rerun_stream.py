"""complexNDM in the Rerun viewer: hidden-state trajectories over a profile, and training logs.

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

Ways out: :func:`save_rrd` (a file), :func:`recording_bytes` (an .rrd in memory, for a download
button), :func:`send_to_viewer` (a viewer the user runs), :func:`serve_recording` (a gRPC server and
the web viewer on 127.0.0.1, for an iframe). The sink is attached before anything is logged.

Loopback only: the SDK's gRPC server is a ``rr.GrpcServerSink(bind_ip="127.0.0.1")``. The SDK's
``serve_web_viewer`` (0.41) has no bind address and listens on every interface, so the web viewer is served by
the ``rerun`` binary shipped in the same wheel, ``rerun --serve-web --bind 127.0.0.1`` given the gRPC
URL (it then hosts the viewer's files only, no second server). That process lives as long as the
returned ``RecordingStream`` (a ``weakref.finalize`` ends it), or until :func:`stop_serving`.
"""
from __future__ import annotations

import colorsys
import math
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
import uuid
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import jax
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from complexndm_core.config import Config
from complexndm_core.data import (INPUT_COLS, TARGET_COLS, DataError, fit_scales, profile_arrays, to_celsius,
                                  validate_scales)
from complexndm_core.diagnostics import ProfileEstimate, eigenvalues_np, estimate_profile
from complexndm_core.experiment import frame_from_info, load_run
from complexndm_core.model import init_params
from complexndm_core.pmsm_bench import DEFAULT_BENCH_HOURS
from complexndm_core.runs import CheckpointError, Run, atomic_write_bytes
from complexndm_core.train import Callback

APPLICATION_ID = "complexndm"
STEP = "step"                     # sequence timeline: model steps (profiles) or training steps (training)
TIME = "time"                     # duration timeline: step * dt_s
TRAIN_STEP = "train_step"         # training steps, when a training log shares a recording with a profile
EPOCH = "epoch"                   # sequence timeline of a training log
LOOPBACK = "127.0.0.1"
FRESH_BENCH = {"source": "synthetic", "bench_seed": 0, "bench_hours": DEFAULT_BENCH_HOURS}  # data of a fresh model
LOSS_KEYS = ("loss", "l_inf", "l_smth", "lr")
UNITS = {"ambient": "°C", "coolant": "°C", "u_d": "V", "u_q": "V", "motor_speed": "rpm", "torque": "Nm",
         "i_d": "A", "i_q": "A", "i_s": "A", "u_s": "V"}
TARGET_COLORS = {"pm": (230, 85, 13), "stator_yoke": (49, 130, 189), "stator_tooth": (49, 163, 84),
                 "stator_winding": (117, 107, 177)}


# --------------------------------------------------------------------------------------------
# What goes into a recording
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TrainingLog:
    """A run's training log: the records of metrics.jsonl and snapshots.jsonl."""
    metrics: tuple = ()           # {"kind": "step"|"epoch", "step", "epoch", loss, l_inf, l_smth, lr | val_rmse_K}
    snapshots: tuple = ()         # {"step", "epoch", "v_log", "theta_log"}


@dataclass(frozen=True)
class ProfileRecording:
    """One profile's hidden states, estimates, measurements and inputs, ready to log (see the module doc)."""
    estimate: ProfileEstimate     # estimate_profile(...) over the whole profile, normalised units
    u: np.ndarray                 # (T, n_inputs) normalised inputs of the same profile
    config: Config                # the model's config (dt_s, P, n_state)
    scales: dict                  # the data's divisors (data.fit_scales / data.json "scales")
    params: dict | None = None    # model parameters, for the eigenvalues (None: not shown)
    profile_id: int | None = None
    label: str = ""               # e.g. "runs/x (best)" or "fresh model, seed 0"
    training: TrainingLog | None = None   # also log this training log (timeline train_step)
    inputs: str = "normalised"    # "normalised" or "physical" units for inputs/*
    trail_steps: int = 200        # steps of trail the plane view shows behind the time cursor
    embedded: bool = False        # the compact layout of a viewer embedded in a page (embedded_blueprint)

    @property
    def name(self) -> str:
        pid = "" if self.profile_id is None else f"profile {self.profile_id}"
        return " · ".join(s for s in (pid, self.label) if s) or "complexNDM profile"

    def blueprint(self) -> rrb.Blueprint:
        if self.embedded:
            return embedded_blueprint(self.config.n_state, trail_steps=self.trail_steps)
        return profile_blueprint(self.config.n_state, trail_steps=self.trail_steps,
                                 training=self.training is not None, eigenvalues=self.params is not None)

    def log(self, rec: rr.RecordingStream) -> None:
        log_profile(rec, self.estimate, self.u, config=self.config, scales=self.scales, params=self.params,
                    profile_id=self.profile_id, label=self.label, inputs=self.inputs)
        if self.training is not None:
            log_training(rec, self.training.metrics, self.training.snapshots, timeline=TRAIN_STEP)


@dataclass(frozen=True)
class TrainingRecording:
    """A training log on its own (timeline ``step`` = training steps)."""
    training: TrainingLog
    label: str = ""

    @property
    def name(self) -> str:
        return " · ".join(s for s in ("training", self.label) if s)

    def blueprint(self) -> rrb.Blueprint:
        return training_blueprint(STEP)

    def log(self, rec: rr.RecordingStream) -> None:
        log_training(rec, self.training.metrics, self.training.snapshots, timeline=STEP)


def build_recording(estimate: ProfileEstimate, u: np.ndarray, *, config: Config, scales: Mapping[str, float],
                    params: dict | None = None, profile_id: int | None = None, label: str = "",
                    training: TrainingLog | None = None, inputs: str = "normalised",
                    trail_steps: int = 200) -> ProfileRecording:
    """Check shapes and bundle what a profile recording shows; raises ``ValueError`` naming the problem."""
    u = np.asarray(u)
    T = estimate.states.shape[0]
    if estimate.states.ndim != 2 or estimate.states.shape[1] != config.n_state:
        raise ValueError(f"the estimate has states of shape {estimate.states.shape}, the config needs "
                         f"(T, {config.n_state})")
    if estimate.y_hat.shape != (T, config.n_targets) or estimate.y.shape != (T, config.n_targets):
        raise ValueError(f"the estimate's y_hat {estimate.y_hat.shape} and y {estimate.y.shape} must both be "
                         f"({T}, {config.n_targets})")
    if u.shape != (T, config.n_inputs):
        raise ValueError(f"the inputs have shape {u.shape}, the estimate needs ({T}, {config.n_inputs})")
    if inputs not in ("normalised", "physical"):
        raise ValueError(f"inputs must be 'normalised' or 'physical' (got {inputs!r})")
    if not (isinstance(trail_steps, int) and trail_steps > 0):
        raise ValueError(f"trail_steps must be a positive integer (got {trail_steps!r})")
    return ProfileRecording(estimate=estimate, u=u, config=config, scales=validate_scales(scales), params=params,
                            profile_id=None if profile_id is None else int(profile_id), label=label,
                            training=training, inputs=inputs, trail_steps=trail_steps)


@dataclass(frozen=True)
class RecordingInputs:
    """What a profile recording is computed from (``profile_recording_inputs``)."""
    params: dict                  # model parameters
    config: Config
    u: np.ndarray                 # (T, 10) normalised inputs of the profile
    y: np.ndarray                 # (T, 4) normalised measured targets
    scales: dict                  # divisors of the data
    profile_id: int
    label: str                    # where the model came from
    training: TrainingLog | None = None   # the run's training log, when asked for

    def build(self, *, training: bool = False, inputs: str = "normalised", trail_steps: int = 200,
              mode: str | None = None) -> ProfileRecording:
        """Run the model over the profile (``estimate_profile``) and bundle the result."""
        if training and self.training is None:
            raise ValueError("no training log to include: a fresh model has none, and a run's is loaded "
                             "with profile_recording_inputs(..., training=True)")
        est = estimate_profile(self.params, self.config, self.u, self.y, mode=mode)
        return build_recording(est, self.u, config=self.config, scales=self.scales, params=self.params,
                               profile_id=self.profile_id, label=self.label,
                               training=self.training if training else None, inputs=inputs,
                               trail_steps=trail_steps)


def profile_recording_inputs(run, profile_id: int, *, which: str = "best", seed: int = 0,
                             config: Config | None = None, bench: dict | None = None, frame=None,
                             training: bool = False) -> RecordingInputs:
    """Gather params, config, one profile's ``u``/``y`` and the scales, for a run folder or a fresh model.

    ``run``: a run folder (path or ``runs.Run``) whose ``which`` parameters ("best", "last", "init"),
    config and data record are used; or ``None`` for a freshly initialised model
    (``init_params(jax.random.key(seed), config or Config())``) on the bench data ``bench``
    (default ``FRESH_BENCH``) with scales fitted on it. ``frame`` re-uses an already loaded raw frame.
    ``training`` also loads the run's metrics.jsonl and snapshots.jsonl.
    Raises ``CheckpointError`` (missing or broken run) or ``DataError`` (unknown profile id).
    """
    if run is None:
        if training:
            raise ValueError("a fresh model has no training log")
        config = config or Config()
        info = dict(bench or FRESH_BENCH)
        df = frame_from_info(info) if frame is None else frame
        scales = fit_scales(df)
        params = init_params(jax.random.key(int(seed)), config)
        label = f"fresh model, seed {int(seed)}"
        log = None
    else:
        run = run if isinstance(run, Run) else Run(run)
        if not run.path.is_dir():
            raise CheckpointError(f"run folder {run.path} does not exist")
        if not run.exists():
            raise CheckpointError(f"{run.path} is not a run folder (it has no config.json)")
        if which not in ("best", "last", "init"):
            raise ValueError(f"which must be 'best', 'last' or 'init' (got {which!r})")
        loaded = load_run(run, which, frame)
        config, df, scales, params = loaded.config, loaded.frame, loaded.scales, loaded.params
        label = f"{run.path.name} ({which})"
        log = TrainingLog(tuple(run.metrics()), tuple(run.snapshots())) if training else None
    _check_profile(df, profile_id)
    u, y = profile_arrays(df, profile_id, scales, config.downsample)
    return RecordingInputs(params=params, config=config, u=u, y=y, scales=dict(scales), profile_id=int(profile_id),
                           label=label, training=log)


def _check_profile(df, profile_id) -> None:
    try:
        pid = int(profile_id)
    except (TypeError, ValueError):
        raise DataError(f"A profile id must be an integer (got {profile_id!r}).") from None
    ids = sorted(int(i) for i in np.unique(df["profile_id"].to_numpy()))
    if pid not in ids:
        raise DataError(f"Profile {pid} is not in the data (available: {', '.join(map(str, ids))}).")


def training_recording(run, *, label: str | None = None) -> TrainingRecording:
    """A run folder's metrics.jsonl and snapshots.jsonl as a recording (timeline ``step`` = training steps)."""
    run = run if isinstance(run, Run) else Run(run)
    if not run.exists():
        raise CheckpointError(f"{run.path} is not a run folder (it has no config.json)")
    metrics, snapshots = run.metrics(), run.snapshots()
    if not metrics and not snapshots:
        raise CheckpointError(f"run {run.path} has no training log yet (metrics.jsonl and snapshots.jsonl are empty)")
    return TrainingRecording(TrainingLog(tuple(metrics), tuple(snapshots)),
                             label=run.path.name if label is None else label)


# --------------------------------------------------------------------------------------------
# Logging into a given stream
# --------------------------------------------------------------------------------------------

def new_stream(*, recording_id: str | None = None, application_id: str = APPLICATION_ID) -> rr.RecordingStream:
    """A fresh, explicit recording stream (never the global one), buffering until a sink is attached."""
    return rr.RecordingStream(application_id, recording_id=recording_id or uuid.uuid4().hex)


def _palette(n: int, saturation: float = 0.7, value: float = 0.95) -> np.ndarray:
    """``n`` well-separated colours (golden-angle hues), uint8 ``(n, 3)``."""
    hues = (np.arange(n) * 0.618033988749895) % 1.0
    return np.asarray([[round(255 * c) for c in colorsys.hsv_to_rgb(h, saturation, value)] for h in hues], np.uint8)


def _time_columns(steps: np.ndarray, dt_s: float) -> list:
    return [rr.TimeColumn(STEP, sequence=steps), rr.TimeColumn(TIME, duration=steps.astype(np.float64) * dt_s)]


def _unit_circle(n: int = 256) -> np.ndarray:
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
    dt = config.dt_s
    done = np.isfinite(states.real).all(axis=1) & np.isfinite(states.imag).all(axis=1) & np.isfinite(y_hat_c).all(axis=1)
    est_steps = np.flatnonzero(done).astype(np.int64)
    all_steps = np.arange(T, dtype=np.int64)
    t_est, t_all = _time_columns(est_steps, dt), _time_columns(all_steps, dt)
    x = states[est_steps]
    re = np.real(x).astype(np.float64)
    im = np.imag(x).astype(np.float64)
    mag = np.abs(x.astype(np.complex128))
    colors = _palette(n_state)

    # hidden states: time series and the complex plane
    for n in range(n_state):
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

    # temperatures, °C
    for k, name in enumerate(TARGET_COLS):
        c = TARGET_COLORS.get(name, (200, 200, 200))
        light = tuple(int(v + 0.55 * (255 - v)) for v in c)
        rec.log(f"temperatures/{name}/estimate", rr.SeriesLines(colors=[c], names=[f"{name} estimate"], widths=[2.0]),
                static=True)
        rec.send_columns(f"temperatures/{name}/estimate", indexes=t_est,
                         columns=rr.Scalars.columns(scalars=y_hat_c[est_steps, k]), strict=True)
        rec.log(f"temperatures/{name}/measured", rr.SeriesLines(colors=[light], names=[f"{name} measured"],
                                                               widths=[1.0]), static=True)
        rec.send_columns(f"temperatures/{name}/measured", indexes=t_all,
                         columns=rr.Scalars.columns(scalars=y_c[:, k]), strict=True)

    # inputs
    u = np.asarray(u, np.float64)
    physical = inputs == "physical"
    for j, (name, c) in enumerate(zip(INPUT_COLS, _palette(len(INPUT_COLS), 0.5, 0.85))):
        values = u[:, j] * (float(scales[name]) if physical else 1.0)
        unit = f" ({UNITS.get(name, '')})" if physical and UNITS.get(name) else ""
        rec.log(f"inputs/{name}", rr.SeriesLines(colors=[c], names=[name + unit], widths=[1.0]), static=True)
        rec.send_columns(f"inputs/{name}", indexes=t_all, columns=rr.Scalars.columns(scalars=values), strict=True)

    # the model: eigenvalues, unit circle, description
    if params is not None:
        lam = eigenvalues_np(params["v_log"], params["theta_log"])
        rec.log("model/unit_circle", rr.LineStrips2D([_unit_circle()], colors=[(160, 160, 160)],
                                                     radii=rr.Radius.ui_points(0.5)), static=True)
        rec.log("model/eigenvalues", rr.Points2D(np.stack([lam.real, lam.imag], axis=1), colors=colors,
                                                 radii=rr.Radius.ui_points(3.0),
                                                 labels=[f"λ{n}" for n in range(len(lam))]), static=True)
    rmse = np.sqrt(np.mean((y_hat_c[est_steps] - y_c[est_steps]) ** 2, axis=0)) if len(est_steps) else np.full(4, np.nan)
    lines = [f"# complexNDM · {'profile ' + str(profile_id) if profile_id is not None else 'profile'}",
             f"{label}" if label else "",
             f"- {T} model steps of {dt:g} s ({T * dt / 3600:.2f} h); states and estimates from step "
             f"{int(est_steps[0]) if len(est_steps) else '-'} on ({len(est_steps)} steps)",
             f"- {n_state} complex hidden states; inputs {inputs}",
             "- RMSE over the estimated steps (K): " + ", ".join(f"{n} {v:.2f}" for n, v in zip(TARGET_COLS, rmse))]
    rec.log("info", rr.TextDocument("\n".join(s for s in lines if s), media_type=rr.MediaType.MARKDOWN), static=True)


def _log_training_statics(rec: rr.RecordingStream) -> None:
    for key, c in zip(LOSS_KEYS + ("val_rmse_K",), _palette(5, 0.75, 0.9)):
        rec.log(f"train/{key}", rr.SeriesLines(colors=[c], names=[key], widths=[1.5]), static=True)
    rec.log("train/unit_circle", rr.LineStrips2D([_unit_circle()], colors=[(160, 160, 160)],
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
    colors = np.tile(_palette(n), (S, 1))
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


# --------------------------------------------------------------------------------------------
# Blueprints
# --------------------------------------------------------------------------------------------

def profile_blueprint(n_state: int, *, trail_steps: int = 200, training: bool = False,
                      eigenvalues: bool = True) -> rrb.Blueprint:
    """Named views: the complex plane (trails of the last ``trail_steps``), the states' time series
    (|x|, Re, Im), the temperatures (estimate vs measured), the inputs; eigenvalues and training as tabs."""
    trail = rrb.VisibleTimeRange(STEP, start=rrb.TimeRangeBoundary.cursor_relative(seq=-int(trail_steps)),
                                 end=rrb.TimeRangeBoundary.cursor_relative())
    plane = rrb.Spatial2DView(name="Complex plane: hidden states", origin="states/plane", time_ranges=trail)
    left = [plane]
    if eigenvalues:
        left.append(rrb.Spatial2DView(name="Eigenvalues", origin="model"))
    left.append(rrb.TextDocumentView(name="About", origin="info"))
    states = rrb.Tabs(*(rrb.TimeSeriesView(name=f"States: {title}", origin="states",
                                           contents=[f"states/x{n}/{part}" for n in range(n_state)])
                        for part, title in (("abs", "|x_n|"), ("re", "Re x_n"), ("im", "Im x_n"))))
    right = rrb.Vertical(rrb.TimeSeriesView(name="Temperatures (°C): estimate vs measured", origin="temperatures"),
                         states,
                         rrb.TimeSeriesView(name="Inputs", origin="inputs"),
                         row_shares=[3, 3, 2])
    main = rrb.Horizontal(rrb.Tabs(*left), right, column_shares=[2, 3], name="Profile")
    if training:
        main = rrb.Tabs(main, _training_container(TRAIN_STEP))
    return rrb.Blueprint(main, rrb.TimePanel(timeline=STEP), collapse_panels=False)


def embedded_blueprint(n_state: int, *, trail_steps: int = 200) -> rrb.Blueprint:
    """The compact layout of a viewer embedded in a page: three views (the complex plane with its
    trail, the temperatures, the states' |x_n|), legends off, and every time series showing the whole
    profile (not a window around the cursor); the time panel collapsed to its timeline bar."""
    trail = rrb.VisibleTimeRange(STEP, start=rrb.TimeRangeBoundary.cursor_relative(seq=-int(trail_steps)),
                                 end=rrb.TimeRangeBoundary.cursor_relative())
    whole = rrb.VisibleTimeRange(STEP, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())
    no_legend = rrb.PlotLegend(visible=False)
    series = [rrb.TimeSeriesView(name="Temperatures (°C): estimate vs measured", origin="temperatures",
                                 plot_legend=no_legend, time_ranges=whole),
              rrb.TimeSeriesView(name="States |x_n|", origin="states", contents=[f"states/x{n}/abs" for n in range(n_state)],
                                 plot_legend=no_legend, time_ranges=whole)]
    main = rrb.Horizontal(rrb.Spatial2DView(name="Complex plane: hidden states", origin="states/plane",
                                            time_ranges=trail),
                          rrb.Vertical(*series), column_shares=[2, 3], name="Profile")
    return rrb.Blueprint(main, rrb.TimePanel(timeline=STEP, state="collapsed"), collapse_panels=True)


def _training_container(timeline: str) -> rrb.Container:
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
    return rrb.Blueprint(_training_container(timeline), rrb.TimePanel(timeline=timeline))


# --------------------------------------------------------------------------------------------
# Ways out: file, bytes, a running viewer, an embedded (served) viewer
# --------------------------------------------------------------------------------------------

def recording_bytes(content, *, recording_id: str | None = None, application_id: str = APPLICATION_ID) -> bytes:
    """The whole recording (data and blueprint) as the bytes of an .rrd file, e.g. for a download button."""
    rec = new_stream(recording_id=recording_id, application_id=application_id)
    mem = rec.memory_recording()
    rec.send_blueprint(content.blueprint(), make_active=True, make_default=True)
    rec.send_recording_name(content.name)
    content.log(rec)
    return mem.drain_as_bytes()


def save_rrd(content, path, *, recording_id: str | None = None, application_id: str = APPLICATION_ID) -> Path:
    """Write the recording to the .rrd file ``path`` (atomically: a temporary name, then renamed)."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory, not an .rrd file name")
    atomic_write_bytes(path, recording_bytes(content, recording_id=recording_id, application_id=application_id))
    return path


def check_viewer_url(url: str, *, reachable: bool = False, timeout_s: float = 5.0) -> tuple[str, int]:
    """Host and port of a viewer URL ``rerun+http://HOST:PORT/proxy``; ``ValueError`` when malformed.

    ``reachable`` also opens a TCP connection to it: ``ConnectionError`` (an ``OSError``) when
    nothing listens there.
    """
    p = urllib.parse.urlsplit(url)
    if p.scheme not in ("rerun", "rerun+http", "rerun+https") or p.path != "/proxy" or not p.hostname:
        raise ValueError(f"{url!r} is not a Rerun viewer URL; use e.g. rerun+http://127.0.0.1:9876/proxy")
    try:
        port = p.port or (443 if p.scheme in ("rerun", "rerun+https") else 80)
    except ValueError:
        raise ValueError(f"{url!r} has an invalid port") from None
    if reachable:
        try:
            socket.create_connection((p.hostname, port), timeout=timeout_s).close()
        except OSError as e:
            raise ConnectionError(f"no Rerun viewer answers at {url} ({e.strerror or e}); start one with "
                                  f"'rerun' or check the address") from None
    return p.hostname, port


def send_to_viewer(content, url: str = "rerun+http://127.0.0.1:9876/proxy", *, timeout_s: float = 30.0,
                   recording_id: str | None = None, application_id: str = APPLICATION_ID) -> rr.RecordingStream:
    """Send the recording to a Rerun viewer the user already runs at ``url`` and wait until it is sent.

    Raises ``ValueError`` for a malformed URL and ``ConnectionError`` (an ``OSError``) when nothing
    listens there or sending does not finish within ``timeout_s``. Returns the stream (keep it to log
    more; dropping it closes the connection; the viewer keeps what it received).
    """
    check_viewer_url(url, reachable=True, timeout_s=min(timeout_s, 5.0))
    rec = new_stream(recording_id=recording_id, application_id=application_id)
    rec.connect_grpc(url, default_blueprint=content.blueprint())
    rec.send_recording_name(content.name)
    content.log(rec)
    try:
        rec.flush(timeout_sec=timeout_s)
    except Exception as e:  # the SDK raises when the flush times out
        raise ConnectionError(f"sending to {url} did not finish within {timeout_s:g} s ({e})") from None
    return rec


def free_port(host: str = LOOPBACK) -> int:
    """A TCP port that is free on ``host`` right now (it may be taken again before it is used)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def viewer_binary() -> Path:
    """The ``rerun`` executable shipped in the rerun-sdk wheel (package ``rerun_cli``)."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
    if not exe.exists():
        raise FileNotFoundError(f"the rerun viewer binary is missing at {exe}")
    return exe


def _stop_process(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5.0)


_SERVED: "weakref.WeakKeyDictionary[rr.RecordingStream, weakref.finalize]" = weakref.WeakKeyDictionary()


def start_web_viewer(grpc_url: str, *, web_port: int | None = None, timeout_s: float = 20.0) -> tuple[subprocess.Popen, str]:
    """Serve the bundled web viewer on 127.0.0.1 (``rerun --serve-web --bind 127.0.0.1``), pointed at
    ``grpc_url``. Returns the process and the page URL; raises ``RuntimeError`` if it does not answer."""
    port = web_port or free_port()
    proc = subprocess.Popen([str(viewer_binary()), "--serve-web", "--bind", LOOPBACK, "--web-viewer-port",
                             str(port), grpc_url], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    page = f"http://{LOOPBACK}:{port}/"
    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"the Rerun web viewer exited with code {proc.returncode} (is port {port} taken?)")
        try:
            with urllib.request.urlopen(page, timeout=1.0) as r:
                if r.status == 200:
                    break
        except (urllib.error.URLError, OSError):
            pass
        if time.monotonic() > deadline:
            _stop_process(proc)
            raise RuntimeError(f"the Rerun web viewer did not answer on {page} within {timeout_s:g} s")
        time.sleep(0.05)
    return proc, f"{page}?url={urllib.parse.quote(grpc_url, safe='')}"


def serve_stream(rec: rr.RecordingStream, *, blueprint: rrb.Blueprint | None = None, grpc_port: int | None = None,
                 web_port: int | None = None, server_memory_limit: str = "512MiB", web_viewer: bool = True) -> str:
    """Attach a gRPC server on 127.0.0.1 to ``rec`` and (``web_viewer``) the web viewer on 127.0.0.1.

    Returns the page URL to show in an iframe (or the gRPC URL when ``web_viewer`` is False). Attach
    it before logging. Keep ``rec`` alive: dropping it ends the server and the web viewer's process.
    ``server_memory_limit`` bounds what the server keeps for viewers that connect late.
    """
    port = grpc_port or free_port()
    try:   # the SDK only logs a failed bind, and would then point the viewer at whoever holds the port
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind((LOOPBACK, port))
    except OSError as e:
        raise OSError(f"port {port} on {LOOPBACK} is not free for the Rerun gRPC server ({e.strerror or e})") from None
    sink = rr.GrpcServerSink(bind_ip=LOOPBACK, port=port, server_memory_limit=server_memory_limit)
    rec.set_sinks(sink, default_blueprint=blueprint)
    grpc_url = f"rerun+http://{LOOPBACK}:{port}/proxy"
    deadline = time.monotonic() + 10.0
    while True:    # the server starts on a thread of its own
        try:
            socket.create_connection((LOOPBACK, port), timeout=0.5).close()
            break
        except OSError:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the Rerun gRPC server did not start on {grpc_url}") from None
            time.sleep(0.02)
    if not web_viewer:
        return grpc_url
    proc, url = start_web_viewer(grpc_url, web_port=web_port)
    _SERVED[rec] = weakref.finalize(rec, _stop_process, proc)
    return url


def serve_recording(content, *, grpc_port: int | None = None, web_port: int | None = None,
                    server_memory_limit: str = "512MiB", web_viewer: bool = True, recording_id: str | None = None,
                    application_id: str = APPLICATION_ID) -> tuple[rr.RecordingStream, str]:
    """Serve the recording for an embedded viewer, on 127.0.0.1 only; returns ``(stream, url)``.

    ``url`` is the web viewer's page (``http://127.0.0.1:PORT/?url=rerun+http://127.0.0.1:GRPC/proxy``).
    The caller keeps ``stream`` alive (e.g. in ``st.cache_resource``): it owns both servers.
    """
    rec = new_stream(recording_id=recording_id, application_id=application_id)
    url = serve_stream(rec, blueprint=content.blueprint(), grpc_port=grpc_port, web_port=web_port,
                       server_memory_limit=server_memory_limit, web_viewer=web_viewer)
    rec.send_recording_name(content.name)
    content.log(rec)
    rec.flush(timeout_sec=30.0)
    return rec, url


def stop_serving(rec: rr.RecordingStream) -> None:
    """End the servers that ``serve_stream``/``serve_recording`` started for ``rec``."""
    fin = _SERVED.pop(rec, None)
    if fin is not None:
        fin()
    rec.disconnect()
