"""Cached calls into ``complexndm_core`` for the pages: every number the explorer shows comes from here.

Results are plain numpy containers keyed on the settings (``st.cache_data``), so a rerun that
changes nothing but the view is fast. Invalid settings raise the core's ``ValueError`` (never cached).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import streamlit as st

from complexndm_core import analysis
from complexndm_core.eigen import check_ring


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
        runs.append(PhaseRun(
            max_phase=phi, eig=analysis.describe_eigenvalues(lam, dt_s), states=np.asarray(states),
            steps=np.asarray(steps), mean_step_t=np.asarray(jnp.mean(steps, axis=-1)),
            mean_step=float(jnp.mean(steps)), response=np.asarray(response),
            overshoot=np.asarray(over), mean_overshoot=float(jnp.mean(over))))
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
