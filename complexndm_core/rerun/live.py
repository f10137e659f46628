"""Live Rerun during training: ``RerunTrainingLogger``'s losses, validation RMSE and eigenvalues as
they move, plus every ``states_every`` steps the hidden states of one fixed validation window, sent
to a viewer while the model trains (``complexndm train --rerun``, the Train page's switch).

Where it goes (:func:`open_live_stream`): a native viewer this process spawns, bound to 127.0.0.1
(where there is no display to open its window on, the web viewer served on 127.0.0.1 instead); a
running viewer (``rerun+http://HOST:PORT/proxy``); or an ``.rrd`` file written as training goes.
"""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from complexndm_core.common.hosts import LOOPBACK
from complexndm_core.data.frames import TARGET_COLS, Split, gather_windows, to_celsius
from complexndm_core.model.config import Config
from complexndm_core.model.metrics import error_metrics
from complexndm_core.model.network import apply_model
from complexndm_core.rerun.log import (
    TARGET_COLORS,
    TRAIN_STEP,
    RerunTrainingLogger,
    new_stream,
    palette,
    training_container,
    unit_circle,
)
from complexndm_core.rerun.serve import check_viewer_url, free_port, serve_stream, viewer_binary

SPAWN = "spawn"                 # open_live_stream's target for a native viewer of our own
WINDOW = "train/window"         # entity prefix of the validation window's states and temperatures


@dataclass(frozen=True)
class Window:
    """One validation window, normalised: what the live recording runs the model on."""
    y_past: np.ndarray          # (P * n_targets,) the P past temperatures, time-major
    u: np.ndarray               # (L, n_inputs) inputs
    y: np.ndarray               # (L, n_targets) measured temperatures
    profile_id: int             # its profile
    start: int                  # its first row in the split's arrays


def validation_window(split: Split, config: Config, index: int | None = None) -> Window:
    """Window ``index`` of the validation split (default: the middle one), fixed for the whole run."""
    i = split.num_windows // 2 if index is None else int(index)
    if not 0 <= i < split.num_windows:
        raise ValueError(f"the validation split has {split.num_windows} windows; window {index} is not one")
    starts = split.starts[i:i + 1]
    y_past, u, y = gather_windows(split.u_all, split.y_all, starts, config.prediction_length, config.estimation_length)
    return Window(y_past=y_past[0], u=u[0], y=y[0], profile_id=int(split.profile_ids[i]), start=int(starts[0]))


def live_blueprint() -> rrb.Blueprint:
    """The training views (losses, learning rate, validation RMSE, eigenvalues) beside the window's
    hidden states on the complex plane and its temperatures, on the ``train_step`` timeline."""
    window = rrb.Vertical(
        rrb.Spatial2DView(name="Validation window: hidden states x_n(k)", origin=f"{WINDOW}/plane"),
        rrb.Spatial2DView(name="Validation window: temperatures (°C) over its steps k", origin=f"{WINDOW}/temperatures"),
        rrb.TimeSeriesView(name="Validation window RMSE (K)", origin=f"{WINDOW}/rmse_K"),
        row_shares=[3, 3, 2])
    return rrb.Blueprint(rrb.Horizontal(training_container(TRAIN_STEP), window, column_shares=[3, 2]),
                         rrb.TimePanel(timeline=TRAIN_STEP), collapse_panels=False)


class LiveTrainingLogger(RerunTrainingLogger):
    """:class:`RerunTrainingLogger` on the ``train_step`` timeline, and every ``states_every`` steps
    (at the snapshots that reach it) the model run over ``window``: each hidden state's trajectory
    ``x_n(0..L)`` as a line strip on the complex plane, the estimated and measured temperatures over
    the window's steps (x: step k, y: °C), and the window's RMSE (K) as a series."""

    def __init__(self, rec: rr.RecordingStream, config: Config, window: Window, scales: dict, *,
                 states_every: int | None = None, flush_every: int = 50):
        super().__init__(rec, timeline=TRAIN_STEP, flush_every=flush_every)
        every = config.snapshot_every if states_every is None else states_every
        if not (isinstance(every, int) and every > 0):
            raise ValueError(f"states_every must be a positive integer (got {every!r})")
        self.config, self.window, self.scales, self.states_every = config, window, scales, every
        self._last: int | None = None
        self._apply = jax.jit(lambda p, y_past, u: apply_model(p, y_past, u, config))
        self._measured_c = np.asarray(to_celsius(np.asarray(window.y, np.float64), scales))
        self._log_window_statics()

    def _log_window_statics(self) -> None:
        k = np.arange(1, self.config.estimation_length + 1, dtype=np.float64)
        strips = [np.stack([k, self._measured_c[:, j]], axis=1) for j in range(len(TARGET_COLS))]
        self.rec.log(f"{WINDOW}/temperatures/measured",
                     rr.LineStrips2D(strips, colors=[(120, 120, 120)] * len(TARGET_COLS),
                                     labels=[f"{t} measured" for t in TARGET_COLS], radii=rr.Radius.ui_points(1.0)),
                     static=True)
        self.rec.log(f"{WINDOW}/plane/unit_circle", rr.LineStrips2D([unit_circle()], colors=[(160, 160, 160)],
                                                                    radii=rr.Radius.ui_points(0.5)), static=True)
        self.rec.log(f"{WINDOW}/rmse_K", rr.SeriesLines(names=["window RMSE"], widths=[1.5]), static=True)
        self.rec.log(f"{WINDOW}/about", rr.TextDocument(
            f"Validation window of profile {self.window.profile_id} (row {self.window.start}): "
            f"P = {self.config.prediction_length} past steps, L = {self.config.estimation_length} estimated steps, "
            f"logged every {self.states_every} training steps."), static=True)

    def on_params(self, step: int, params: dict) -> None:
        if self._last is not None and step - self._last < self.states_every:
            return
        self._last = step
        self.log_window(step, params)

    def log_window(self, step: int, params: dict) -> None:
        """The model with ``params`` over the window, logged at training step ``step``."""
        y_hat, states = self._apply(params, jnp.asarray(self.window.y_past[None], jnp.float32),
                                    jnp.asarray(self.window.u[None], jnp.float32))
        x = np.asarray(states[0], np.complex128)                                 # (L + 1, n_state)
        y_c = np.asarray(to_celsius(np.asarray(y_hat[0], np.float64), self.scales))  # (L, 4)
        self.rec.set_time(TRAIN_STEP, sequence=int(step))
        self.rec.log(f"{WINDOW}/plane/states",
                     rr.LineStrips2D([np.stack([x[:, n].real, x[:, n].imag], axis=1) for n in range(x.shape[1])],
                                     colors=palette(x.shape[1]), radii=rr.Radius.ui_points(1.0),
                                     labels=[f"x{n}" for n in range(x.shape[1])]))
        k = np.arange(1, y_c.shape[0] + 1, dtype=np.float64)
        self.rec.log(f"{WINDOW}/temperatures/estimate",
                     rr.LineStrips2D([np.stack([k, y_c[:, j]], axis=1) for j in range(len(TARGET_COLS))],
                                     colors=[TARGET_COLORS[t] for t in TARGET_COLS], radii=rr.Radius.ui_points(1.5),
                                     labels=[f"{t} estimate" for t in TARGET_COLS]))
        rmse = error_metrics(y_c, self._measured_c, TARGET_COLS)["test_rmse_K"]
        self.rec.log(f"{WINDOW}/rmse_K", rr.Scalars(rmse))


def open_live_stream(target: str, *, blueprint: rrb.Blueprint | None = None,
                     timeout_s: float = 20.0) -> tuple[rr.RecordingStream, str, subprocess.Popen | None]:
    """A recording stream with its sink attached, before anything is logged: ``(stream, where, viewer)``.

    ``target``: :data:`SPAWN` starts the native viewer bound to 127.0.0.1 on a free port (``viewer``
    is its process; the SDK's own ``rr.spawn`` binds every interface), or, where :func:`no_display`
    says it could not open a window, serves the recording and the web viewer on 127.0.0.1
    (``rerun_serve.serve_stream``; ``where`` then says why and gives the page to open); a
    ``rerun+http://`` URL connects to a running viewer (``ConnectionError`` when nothing answers);
    anything else is an ``.rrd`` file written as training goes. Keep the stream alive while training
    logs to it (dropping it ends a served viewer).
    """
    blueprint = live_blueprint() if blueprint is None else blueprint
    rec = new_stream()
    proc = None
    missing = no_display() if target == SPAWN else None
    if missing:
        url = serve_stream(rec, blueprint=blueprint)
        return rec, (f"the web viewer on 127.0.0.1, since {missing} for a native viewer: open {url} in a "
                     f"browser"), None
    if target == SPAWN:
        port = free_port()
        proc = subprocess.Popen([str(viewer_binary()), "--bind", LOOPBACK, "--port", str(port)],
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
        url = f"rerun+http://{LOOPBACK}:{port}/proxy"
        _wait_for_port(LOOPBACK, port, proc, timeout_s)
        rec.connect_grpc(url, default_blueprint=blueprint)
        return rec, f"a Rerun viewer on {url}", proc
    check_target(target)
    if "://" in target:
        rec.connect_grpc(target, default_blueprint=blueprint)
        return rec, target, None
    Path(target).parent.mkdir(parents=True, exist_ok=True)
    rec.save(target, default_blueprint=blueprint)
    return rec, target, None


def no_display(environ=None, platform: str | None = None) -> str | None:
    """Why a native viewer could open no window here (in words), or ``None`` when it can: on Linux
    and the BSDs the viewer's window needs ``DISPLAY`` (X11) or ``WAYLAND_DISPLAY`` /
    ``WAYLAND_SOCKET`` (Wayland); without them it exits at once (winit: "neither WAYLAND_DISPLAY nor
    WAYLAND_SOCKET nor DISPLAY is set")."""
    env = os.environ if environ is None else environ
    platform = sys.platform if platform is None else platform
    if platform.startswith(("win", "darwin")):
        return None
    if any(env.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")):
        return None
    return "no display is set (DISPLAY and WAYLAND_DISPLAY are empty)"


def check_target(target: str) -> None:
    """``ValueError`` (or ``ConnectionError``, ``IsADirectoryError``: both ``OSError``) with one
    sentence unless ``target`` is :data:`SPAWN`, a viewer URL that answers, or an ``.rrd`` file name."""
    if target == SPAWN:
        return
    if "://" in target:
        check_viewer_url(target, reachable=True)
        return
    if Path(target).is_dir():
        raise IsADirectoryError(f"--rerun {target} is a directory, not an .rrd file name")
    if Path(target).suffix != ".rrd":
        raise ValueError(f"--rerun takes a rerun+http:// viewer URL or an .rrd file name (got {target!r})")


def _wait_for_port(host: str, port: int, proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"the Rerun viewer exited with code {proc.returncode} before it listened on "
                               f"{host}:{port} (no display?); pass --rerun FILE.rrd or a viewer URL instead")
        try:
            socket.create_connection((host, port), timeout=0.5).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                proc.terminate()
                raise RuntimeError(f"the Rerun viewer did not listen on {host}:{port} within {timeout_s:g} s") from None
            time.sleep(0.1)
