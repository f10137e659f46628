"""What a trained model learned: whole-profile estimates (the paper's sliding-window protocol,
Fig. 8), the hidden states behind them, each mode's share in each temperature, and how far the
eigenvalues moved from their initialisation (section IV-E)."""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import numpy as np

from complexndm_core.data.frames import gather_windows
from complexndm_core.model.config import Config
from complexndm_core.model.eigen import eigenvalues
from complexndm_core.model.network import apply_model


@dataclass(frozen=True)
class ProfileEstimate:
    """Estimates over one whole profile, in normalised units, one row per model step.

    The first ``P`` steps are the initial measurements the first window starts from (NaN here).
    Steps are covered by windows tiled with stride ``L``; a remainder shorter than ``L`` is covered
    by one more window ending at the last step (``tail_start`` marks its first estimated step; the
    test metrics use the tiled windows only, as the paper does).
    """
    y_hat: np.ndarray       # (T, n_targets) estimates, NaN where none
    y: np.ndarray           # (T, n_targets) measurements
    states: np.ndarray      # (T, n_state) complex hidden state at each step, NaN where none
    window_starts: np.ndarray  # (W,) first estimated step of each window
    tail_start: int | None  # first step estimated by the extra end-aligned window, if any


def profile_window_starts(length: int, prediction_length: int, estimation_length: int) -> tuple[np.ndarray, int | None]:
    """Window starts tiled by ``L`` over a profile of ``length`` steps, plus an end-aligned one."""
    P, L = prediction_length, estimation_length
    if length < P + L:
        raise ValueError(f"the profile has {length} steps, fewer than one window ({P} + {L})")
    tiled = np.arange(0, length - P - L + 1, L)
    covered_to = tiled[-1] + P + L
    if covered_to < length:
        return np.append(tiled, length - P - L), int(covered_to)
    return tiled, None


@partial(jax.jit, static_argnames=("config", "mode"))
def _profile_windows(params, u, y, starts, config: Config, mode: str | None):
    y_past, uw, _ = gather_windows(u, y, starts, config.prediction_length, config.estimation_length)
    return apply_model(params, y_past, uw, config, mode=mode)


def estimate_profile(params, config: Config, u: np.ndarray, y: np.ndarray, mode: str | None = None) -> ProfileEstimate:
    """Run a model over a whole normalised profile ``u (T, n_inputs)``, ``y (T, n_targets)``; the
    windows run in one call compiled once per config, mode and profile length (an edited model's
    parameters, same shapes, re-use it)."""
    P, L = config.prediction_length, config.estimation_length
    starts, tail = profile_window_starts(len(u), P, L)
    put = jax.device_put            # not jnp.asarray, which compiles a conversion per new shape
    y_hat_w, states_w = _profile_windows(params, put(np.asarray(u)), put(np.asarray(y)), put(np.asarray(starts, np.int32)),
                                         config, mode)
    y_hat_w, states_w = np.asarray(y_hat_w), np.asarray(states_w)[:, 1:]
    T = len(u)
    y_hat = np.full((T, config.n_targets), np.nan, np.float32)
    states = np.full((T, config.n_state), np.nan, np.complex64)
    for w, s in enumerate(starts):        # later windows (the tail) only fill what is still empty
        sl = slice(s + P, s + P + L)
        empty = np.isnan(y_hat[sl, 0])
        y_hat[sl][empty] = y_hat_w[w][empty]
        states[sl][empty] = states_w[w][empty]
    return ProfileEstimate(y_hat=y_hat, y=np.asarray(y, np.float32), states=states,
                           window_starts=starts + P, tail_start=tail)


def mode_contributions(params, states: np.ndarray) -> np.ndarray:
    """Each state's term in each output, ``Re(C[n, k] x_n(t))``: real ``(T, n_state, n_targets)``.

    Summed over ``n`` it is the model's output ``y_t = Re(C x_t)`` exactly.
    """
    c = np.asarray(params["C"]["w_re"], np.float64) + 1j * np.asarray(params["C"]["w_im"], np.float64)
    return np.real(np.asarray(states, np.complex128)[:, :, None] * c[None, :, :])


def pair_contributions(contrib: np.ndarray) -> np.ndarray:
    """Each mode's term, its two states (``n`` and its conjugate ``n + N/2``) together:
    ``(..., n_state, n_targets)`` -> ``(..., n_state / 2, n_targets)``."""
    half = contrib.shape[-2] // 2
    return contrib[..., :half, :] + contrib[..., half:, :]


def mode_shares(params, states: np.ndarray) -> np.ndarray:
    """Each state's share in each target: ``|C[n, k]| * rms_t |x_n(t)|``, normalised to sum to 1 per
    target. Real ``(n_state, n_targets)``; NaN rows of ``states`` are ignored."""
    c = np.abs(np.asarray(params["C"]["w_re"], np.float64) + 1j * np.asarray(params["C"]["w_im"], np.float64))
    x = np.asarray(states, np.complex128)
    x = x[~np.isnan(x).any(axis=1)]
    size = np.sqrt(np.mean(np.abs(x) ** 2, axis=0))           # (n_state,)
    w = c * size[:, None]
    return w / np.maximum(w.sum(axis=0, keepdims=True), np.finfo(np.float64).tiny)


def eigen_movement(init_params, learned_params) -> np.ndarray:
    """``|lambda_learned - lambda_init|`` per eigenvalue, real ``(n_state,)``."""
    a = np.asarray(eigenvalues(init_params["v_log"], init_params["theta_log"]), np.complex128)
    b = np.asarray(eigenvalues(learned_params["v_log"], learned_params["theta_log"]), np.complex128)
    return np.abs(b - a)


def eigenvalues_np(v_log, theta_log) -> np.ndarray:
    """All eigenvalues ``[lambda, conj(lambda)]`` of ``eigen.eigenvalues`` for saved or snapshot
    parameters (lists or arrays), complex128 numpy ``(n_state,)``."""
    lam = eigenvalues(jax.device_put(np.asarray(v_log, np.float32)), jax.device_put(np.asarray(theta_log, np.float32)))
    return np.asarray(lam).astype(np.complex128)


def snapshot_eigenvalues(snapshots: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """Steps ``(S,)`` and all eigenvalues ``(S, n_state)`` of a run's snapshot log."""
    steps = np.array([s["step"] for s in snapshots], np.int64)
    return steps, np.stack([eigenvalues_np(s["v_log"], s["theta_log"]) for s in snapshots])

