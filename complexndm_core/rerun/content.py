"""What goes into a Rerun recording: a profile's estimate, inputs and measurements (and optionally
its run's training log), or a training log on its own, checked and bundled from a run folder or a
fresh model.

A content object has a ``name``, a ``blueprint()`` and ``log(rec)`` (:mod:`rerun_log` does the
logging); :mod:`rerun_serve` sends it to a file, to bytes, to a viewer or to an embedded viewer.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import jax
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from complexndm_core.common.files import CheckpointError
from complexndm_core.data.bench import DEFAULT_BENCH_HOURS
from complexndm_core.data.frames import DataError, fit_scales, profile_arrays, validate_scales
from complexndm_core.model.config import Config
from complexndm_core.model.network import init_params
from complexndm_core.readouts.diagnostics import ProfileEstimate, estimate_profile
from complexndm_core.readouts.experiment import frame_from_info, load_run
from complexndm_core.rerun.log import (
    STEP,
    TRAIN_STEP,
    embedded_blueprint,
    log_profile,
    log_training,
    profile_blueprint,
    training_blueprint,
)
from complexndm_core.runs.folder import Run

FRESH_BENCH = {"source": "synthetic", "bench_seed": 0, "bench_hours": DEFAULT_BENCH_HOURS}  # data of a fresh model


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
    window: tuple | None = None   # (first, last) step of one window the viewer opens on, or None

    @property
    def name(self) -> str:
        pid = "" if self.profile_id is None else f"profile {self.profile_id}"
        return " · ".join(s for s in (pid, self.label) if s) or "complexNDM profile"

    def blueprint(self) -> rrb.Blueprint:
        if self.embedded:
            return embedded_blueprint(self.config.n_state, trail_steps=self.trail_steps, window=self.window)
        return profile_blueprint(self.config.n_state, trail_steps=self.trail_steps,
                                 training=self.training is not None, eigenvalues=self.params is not None,
                                 window=self.window)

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
        run = Run(run)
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
    run = Run(run)
    if not run.exists():
        raise CheckpointError(f"{run.path} is not a run folder (it has no config.json)")
    metrics, snapshots = run.metrics(), run.snapshots()
    if not metrics and not snapshots:
        raise CheckpointError(f"run {run.path} has no training log yet (metrics.jsonl and snapshots.jsonl are empty)")
    return TrainingRecording(TrainingLog(tuple(metrics), tuple(snapshots)),
                             label=run.path.name if label is None else label)
