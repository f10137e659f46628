"""Cached calls into ``complexndm_core`` for the pages: every number the explorer shows comes from here.

Results are plain numpy containers keyed on the settings (``st.cache_data``), so a rerun that
changes nothing but the view is fast. Invalid settings raise the core's ``ValueError`` (never cached).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import streamlit as st

from complexndm_core.common.series import thin
from complexndm_core.data import baselines
from complexndm_core.data.frames import TARGET_COLS, fit_scales, profile_arrays, to_celsius
from complexndm_core.model.config import Config
from complexndm_core.model.eigen import check_ring
from complexndm_core.model.metrics import error_metrics
from complexndm_core.readouts import analysis, anatomy, cycles, report, surgery, whatif
from complexndm_core.readouts.diagnostics import estimate_profile, profile_window_starts, snapshot_eigenvalues
from complexndm_core.readouts.experiment import cached_frame, data_fingerprint, load_run, prepare_data, run_linear
from complexndm_core.rerun import content as rerun_content
from complexndm_core.runs.folder import Run, data_cache_dir


@dataclass(frozen=True)
class Ring:
    n_unique: int              # number of unique eigenvalues
    r_min: float               # inner radius of the ring
    r_max: float               # outer radius of the ring
    max_phase: float           # phase bound Phi, radians
    seed: int                  # PRNG seed of the sample
    lam: np.ndarray            # complex (n,) unique eigenvalues
    unique: dict               # describe_eigenvalues of lam: numpy (n,) columns
    conj: dict                 # describe_eigenvalues of conj(lam)
    stats: analysis.RingStats  # |lambda|^2 and phase against their uniform densities


@st.cache_data(max_entries=64, show_spinner="Sampling the ring…")
def ring(n_unique: int, r_min: float, r_max: float, max_phase: float, seed: int, dt_s: float) -> Ring:
    """Sample a ring (paper section III-B) and describe it for a model step of ``dt_s`` seconds."""
    check_ring(r_min, r_max, max_phase)
    lam = analysis.ring_eigenvalues(jax.random.PRNGKey(seed), n_unique, r_min, r_max, max_phase)
    both = analysis.describe_eigenvalues(jnp.concatenate([lam, jnp.conj(lam)]), dt_s)   # [lambda, conj]
    return Ring(
        n_unique=n_unique, r_min=r_min, r_max=r_max, max_phase=max_phase, seed=seed,
        lam=np.asarray(lam),
        unique={k: v[:n_unique] for k, v in both.items()},
        conj={k: v[n_unique:] for k, v in both.items()},
        stats=analysis.ring_statistics(lam, r_min, r_max, max_phase),
    )


@dataclass(frozen=True)
class PhaseRun:
    max_phase: float           # phase bound Phi, radians
    eig: dict                  # describe_eigenvalues of the unique eigenvalues, numpy (N,) columns
    states: np.ndarray         # complex (L+1, N) trajectory x_0..x_L
    steps: np.ndarray          # real (L, N) |x_t - x_{t-1}|
    mean_step_t: np.ndarray    # real (L,) steps averaged over the states
    mean_step: float           # mean of steps over t and the states
    response: np.ndarray       # real (L+1, N) normalised real step response from rest
    overshoot: np.ndarray      # real (N,) max_t response - 1
    mean_overshoot: float      # mean of overshoot over the states
    travel: np.ndarray         # real (N,) excess travel sum_t |response_t - response_{t-1}| - 1
    mean_travel: float         # mean of travel over the states


@dataclass(frozen=True)
class PhaseStudy:
    n_states: int              # N: states, one eigenvalue each
    r_min: float               # ring radii shared by every setting
    r_max: float
    n_steps: int               # L: recurrent steps
    seed: int                  # PRNG seed of the rings and of x0
    step_input: bool           # unit step instead of zero input
    x0: np.ndarray             # complex (N,) initial states shared by every setting
    runs: tuple                # one PhaseRun per max phase

    def curve_settings(self) -> dict:
        """The keyword arguments of :func:`step_curve` for this study."""
        return {"n_states": self.n_states, "r_min": self.r_min, "r_max": self.r_max, "n_steps": self.n_steps,
                "seed": self.seed, "step_input": self.step_input}


def _keys(seed: int) -> tuple[jax.Array, jax.Array]:
    k_ring, k_x0 = jax.random.split(jax.random.PRNGKey(seed))
    return k_ring, k_x0


@st.cache_data(max_entries=32, show_spinner="Running the recurrence…")
def phase_study(max_phases: tuple[float, ...], n_states: int, r_min: float, r_max: float,
                n_steps: int, seed: int, step_input: bool, dt_s: float) -> PhaseStudy:
    """Trajectories of rings that differ only in their phase bound (Fig. 5), from the same x0."""
    for phi in max_phases:
        check_ring(r_min, r_max, phi)
    k_ring, k_x0 = _keys(seed)
    x0 = analysis.initial_states(k_x0, n_states)
    runs = []
    for phi in max_phases:
        lam = analysis.ring_eigenvalues(k_ring, n_states, r_min, r_max, phi)
        states = analysis.trajectories(lam, x0, n_steps, step_input=step_input)
        steps = analysis.step_sizes(states)
        response = analysis.step_response(lam, n_steps)
        over = analysis.overshoot(response)
        travel = analysis.excess_travel(response)
        runs.append(PhaseRun(
            max_phase=phi, eig=analysis.describe_eigenvalues(lam, dt_s), states=np.asarray(states),
            steps=np.asarray(steps), mean_step_t=np.asarray(jnp.mean(steps, axis=-1)),
            mean_step=float(jnp.mean(steps)), response=np.asarray(response),
            overshoot=np.asarray(over), mean_overshoot=float(jnp.mean(over)),
            travel=np.asarray(travel), mean_travel=float(jnp.mean(travel))))
    return PhaseStudy(n_states=n_states, r_min=r_min, r_max=r_max, n_steps=n_steps, seed=seed,
                      step_input=step_input, x0=np.asarray(x0), runs=tuple(runs))


PHASE_GRID_PI = tuple(float(p) for p in np.linspace(0.01, 1.0, 45))   # max phases of the curve, units of pi


@st.cache_data(max_entries=32, show_spinner="Sweeping the phase bound…")
def step_curve(n_states: int, r_min: float, r_max: float, n_steps: int, seed: int,
               step_input: bool) -> tuple[np.ndarray, np.ndarray]:
    """Mean step size ``|x_t - x_{t-1}|`` against the phase bound: ``(phases in units of pi, means)``."""
    check_ring(r_min, r_max, PHASE_GRID_PI[0] * math.pi)
    k_ring, k_x0 = _keys(seed)
    x0 = analysis.initial_states(k_x0, n_states)
    means = analysis.mean_step_size_by_phase(k_ring, [p * math.pi for p in PHASE_GRID_PI], n_states,
                                             r_min, r_max, x0, n_steps, step_input=step_input)
    return np.asarray(PHASE_GRID_PI), np.asarray(means)


# --------------------------------------------------------------------------- runs

@st.cache_resource(max_entries=4, show_spinner="Loading the data…")
def frame(info_json: str):
    """The raw frame a run's data record names, through the data cache beside the runs folder
    (``experiment.cached_frame``: the bench simulated, a CSV read, once). Shared and read-only:
    ``info_json`` is ``json.dumps(data_info, sort_keys=True)`` without scales."""
    info = json.loads(info_json)
    return cached_frame(info, data_cache_dir(), fingerprint(info_json, _file_stamp(info)))


def info_key(info: dict) -> str:
    """The cache key of :func:`frame`: the data record without its scales and window counts."""
    keep = {k: v for k, v in info.items() if k in ("source", "bench_seed", "bench_hours")}
    return json.dumps(keep, sort_keys=True)


def _file_stamp(info: dict) -> tuple:
    """A CSV source's size and modification time (the key under which its fingerprint is kept)."""
    try:
        st_ = Path(info["source"]).stat() if info["source"] != "synthetic" else None
    except OSError:          # a missing CSV: data_fingerprint names it in one sentence
        return ()
    return () if st_ is None else (st_.st_size, st_.st_mtime_ns)


@st.cache_data(max_entries=16, show_spinner=False)
def fingerprint(info_json: str, stamp: tuple) -> str:
    """``experiment.data_fingerprint`` of a data record, kept while a CSV's size and time (``stamp``) stay."""
    return data_fingerprint(json.loads(info_json))


def profile_ids(info: dict) -> list[int]:
    df = frame(info_key(info))
    return sorted(int(p) for p in np.unique(df["profile_id"].to_numpy()))


@dataclass(frozen=True)
class RunEigen:
    """A run's eigenvalues: initial and learned, per-eigenvalue rows, and the training snapshots."""
    config: dict               # the run's Config as a dict
    lam_init: np.ndarray       # complex (n_state,) at initialisation, [lambda, conj(lambda)]
    lam: np.ndarray            # complex (n_state,) of the chosen checkpoint
    rows: dict                 # report.eigen_rows (with shares when a profile was given)
    snap_steps: np.ndarray     # (S,) training steps of the snapshots (thinned)
    snap_lam: np.ndarray       # complex (S, n_state)
    spectral_radius: float


@st.cache_data(max_entries=16, show_spinner="Reading the run's eigenvalues…")
def run_eigen(run_dir: str, which: str, stamp: float, dt_s: float, profile_id: int | None = None,
              max_snapshots: int = 150) -> RunEigen:
    """Eigenvalues of a run folder's ``which`` checkpoint against ``init.npz`` (``stamp``: its mtime)."""
    run = Run(run_dir)
    p0, p = run.params("init"), run.params(which)
    states = run_profile(run_dir, which, stamp, profile_id).states if profile_id is not None else None
    rows = report.eigen_rows(p0, p, dt_s, states)
    snaps = thin(run.snapshots(), max_snapshots)
    steps, lam_s = snapshot_eigenvalues(snaps) if snaps else (np.zeros(0, np.int64), np.zeros((0, 0), complex))
    lam = rows["re"] + 1j * rows["im"]
    lam0 = rows["magnitude_init"] * np.exp(1j * math.pi * rows["phase_pi_init"])
    return RunEigen(config=run.config().to_dict(), lam_init=lam0, lam=lam, rows=rows, snap_steps=np.asarray(steps),
                    snap_lam=np.asarray(lam_s), spectral_radius=float(np.max(rows["magnitude"])))


@dataclass(frozen=True)
class RunProfile:
    """A run's whole-profile estimate (the paper's sliding windows, Fig. 8), in °C and K."""
    profile_id: int
    dt_s: float
    hours: np.ndarray          # (T,) time of each model step, h
    y_hat_c: np.ndarray        # (T, 4) estimates, °C (NaN over the first P steps)
    y_c: np.ndarray            # (T, 4) measurements, °C
    states: np.ndarray         # complex (T, n_state)
    contrib_K: np.ndarray      # (T, n_state, 4) Re(C[n, k] x_n(t)) in K
    window_starts: np.ndarray  # (W,) first estimated step of each window
    tail_start: int | None
    metrics: dict              # report.profile_metrics (tiled windows)


@st.cache_data(max_entries=8, show_spinner="Running the model over the whole profile…")
def run_profile(run_dir: str, which: str, stamp: float, profile_id: int) -> RunProfile:
    """The run's estimate of one whole profile with its ``which`` parameters (``stamp``: the
    checkpoint's mtime, for the cache)."""
    run = Run(run_dir)
    loaded = load_run(run, which, frame(info_key(run.data_info())))
    config, scales, params = loaded.config, loaded.scales, loaded.params
    u, y = loaded.profile(profile_id)
    est = estimate_profile(params, config, u, y)
    T = len(u)
    return RunProfile(
        profile_id=int(profile_id), dt_s=config.dt_s, hours=np.arange(T) * config.dt_s / 3600.0,
        y_hat_c=np.asarray(to_celsius(np.asarray(est.y_hat, np.float64), scales)),
        y_c=np.asarray(to_celsius(np.asarray(est.y, np.float64), scales)),
        states=est.states, contrib_K=report.contributions_kelvin(params, est.states, scales),
        window_starts=est.window_starts, tail_start=est.tail_start, metrics=report.profile_metrics(est, scales))


@st.cache_data(max_entries=16, show_spinner="Counting the training windows…")
def train_window_count(info_json: str, config_json: str) -> int:
    """How many training windows the config (``Config.to_dict`` as JSON) gets from the data
    :func:`info_key` names: what a plan's steps are counted from."""
    config = Config.from_dict(json.loads(config_json))
    return prepare_data(config, json.loads(info_json), frame=frame(info_json)).train.num_windows


@dataclass(frozen=True)
class ProfileBaselines:
    """Persistence and the linear model over a whole profile, in the model's windows (Fig. 8 layout)."""
    y_hat_c: dict              # name -> (T, 4) estimates, °C (NaN where no window estimates)
    metrics: dict              # name -> Table III metrics over the steps the model's metrics use


@st.cache_data(max_entries=8, show_spinner="Running the baselines over the whole profile…")
def run_profile_baselines(run_dir: str, which: str, stamp: float, profile_id: int) -> ProfileBaselines:
    """Both baselines (``complexndm_core.data.baselines``) over the profile :func:`run_profile` estimates,
    the linear model the run's own (its ``linear.npz``, or fitted again on its training split)."""
    run = Run(run_dir)
    config, info = run.config(), run.data_info()
    df = frame(info_key(info))
    scales = info.get("scales") or fit_scales(df)
    P, L = config.prediction_length, config.estimation_length
    u, y = profile_arrays(df, int(profile_id), scales, config.downsample)
    starts, tail = profile_window_starts(len(u), P, L)
    est = baselines.profile_baselines(run_linear(run, config, {**info, "scales": scales}, frame=df), u, y, P, L,
                                      starts)
    y_c = np.asarray(to_celsius(np.asarray(y, np.float64), scales))
    out, metrics = {}, {}
    for name, y_hat in est.items():
        out[name] = np.asarray(to_celsius(y_hat, scales))
        keep = np.isfinite(out[name]).all(axis=1)
        if tail is not None:
            keep[tail:] = False
        metrics[name] = error_metrics(out[name][keep], y_c[keep], TARGET_COLS)
    return ProfileBaselines(y_hat_c=out, metrics=metrics)


@st.cache_resource(max_entries=6, show_spinner="Building the Rerun recording…")
def recording(run_dir: str | None, which: str, stamp: float, profile_id: int, *, seed: int = 0,
              training: bool = False, inputs: str = "normalised", trail_steps: int = 200):
    """The content of a Rerun profile recording (``rerun_content.ProfileRecording``) of a run folder,
    or of a freshly initialised model (``run_dir=None``: ``Config()`` on the default bench)."""
    if run_dir is None:
        df = frame(info_key(rerun_content.FRESH_BENCH))
        ins = rerun_content.profile_recording_inputs(None, profile_id, seed=seed, bench=rerun_content.FRESH_BENCH,
                                                     frame=df)
    else:
        info = Run(run_dir).data_info()
        ins = rerun_content.profile_recording_inputs(run_dir, profile_id, which=which, frame=frame(info_key(info)),
                                          training=training)
    return ins.build(training=training, inputs=inputs, trail_steps=trail_steps)


# --------------------------------------------------------------------------- where it errs, surgery

@st.cache_data(max_entries=8, show_spinner="Running the model and both baselines over the test windows…")
def run_anatomy(run_dir: str, which: str, stamp: float, n_bins: int = anatomy.N_BINS) -> anatomy.Anatomy:
    """``anatomy.run_anatomy`` of a run folder (what ``complexndm diagnose`` prints): read from the
    run folder when saved there for this checkpoint and data, else computed (and saved)."""
    info = Run(run_dir).data_info()
    key = info_key(info)
    return anatomy.cached_run_anatomy(run_dir, which, frame=lambda: frame(key), n_bins=n_bins,
                                      fingerprint=fingerprint(key, _file_stamp(info)))


@st.cache_resource(max_entries=4, show_spinner="Loading the run…")
def loaded_run(run_dir: str, which: str, stamp: float):
    """The run's parameters with its data (``experiment.load_run``), shared and read-only."""
    return load_run(Run(run_dir), which, frame(info_key(Run(run_dir).data_info())))


@dataclass(frozen=True)
class EditedProfile:
    """An edited model's estimate of one whole profile beside the unedited one's, °C and K."""
    y_hat_c: np.ndarray        # (T, 4) the edited model's estimates, °C
    states: np.ndarray         # complex (T, n_state)
    metrics: dict              # report.profile_metrics of the edited estimate
    seconds: float             # the time to apply the edits and estimate the profile


@st.cache_data(max_entries=32, show_spinner=False)
def edited_profile(run_dir: str, which: str, stamp: float, profile_id: int, edits: tuple[str, ...]) -> EditedProfile:
    """The profile estimated by the run's parameters with ``edits`` applied (``surgery.apply_edits``)."""
    loaded = loaded_run(run_dir, which, stamp)
    u, y = loaded.profile(profile_id)
    t0 = time.perf_counter()
    est = estimate_profile(surgery.apply_edits(loaded.params, edits), loaded.config, u, y)
    seconds = time.perf_counter() - t0
    return EditedProfile(y_hat_c=np.asarray(to_celsius(np.asarray(est.y_hat, np.float64), loaded.scales)),
                         states=est.states, metrics=report.profile_metrics(est, loaded.scales), seconds=seconds)


@st.cache_data(max_entries=8, show_spinner="Evaluating every reduced model on the test windows…")
def ablation(run_dir: str, which: str, stamp: float) -> surgery.Ablation:
    """``surgery.ablation_curve`` of a run on its test windows."""
    loaded = loaded_run(run_dir, which, stamp)
    test = prepare_data(loaded.config.replace(num_samples=1), loaded.info, scales=loaded.scales,
                        frame=loaded.frame).test
    return surgery.ablation_curve(loaded.params, test, loaded.config)


# --------------------------------------------------------------------------- what if

@st.cache_data(max_entries=8, show_spinner="Running the model over the cycle…")
def run_whatif(run_dir: str, which: str, stamp: float, table: pd.DataFrame, start_c: tuple[float, ...] | None,
               anchor: bool) -> whatif.WhatIf:
    """:func:`whatif.run_whatif` of a run over the cycle ``table`` (segments or Kaggle rows; a bad one
    raises ``cycles.CycleError``) from ``start_c`` (°C, or None for the cycle's default)."""
    run = Run(run_dir)
    return whatif.run_whatif(run, cycles.read_cycle(table), start_c, which=which, anchor=anchor,
                             frame=frame(info_key(run.data_info())))


@st.cache_data(max_entries=8, show_spinner=False)
def run_training_ranges(run_dir: str) -> dict:
    """``column -> (low, high)`` of the run's training profiles (:func:`whatif.training_ranges`)."""
    run = Run(run_dir)
    return whatif.training_ranges(frame(info_key(run.data_info())), run.config())
