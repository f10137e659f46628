"""Read-outs of an eigenvalue set for teaching and debugging (paper sections III-B, III-C, IV).

* Time scales: the time constant ``tau = -dt / ln|lambda|`` and the period ``2 pi dt / theta``.
* Ring statistics: ``|lambda|^2`` must be uniform on ``[r_min^2, r_max^2]`` and the phase uniform
  on ``(0, max_phase]`` (section III-B); a one-sample Kolmogorov-Smirnov test checks both.
* Trajectories ``x_t = lambda x_{t-1} + u_t`` with zero or unit-step input (Fig. 5), their step
  sizes ``|x_t - x_{t-1}|`` (the smoothness loss of section III-D) and real step responses.

Array functions take and return JAX arrays; the statistics return numpy arrays and floats, since
they feed tables and figures.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from complexndm_core.model.eigen import init_eigen_params, unique_eigenvalues
from complexndm_core.model.recurrence import linear_recurrence

# --------------------------------------------------------------------------- time scales

def _check_dt(dt_s: float) -> None:
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be a positive number of seconds (got {dt_s!r})")


def _time_constants(lam: jax.Array, dt_s) -> jax.Array:
    log_r = jnp.log(jnp.abs(lam))
    return jnp.where(log_r == 0.0, jnp.inf, -dt_s / jnp.where(log_r == 0.0, -1.0, log_r))


def _periods(lam: jax.Array, dt_s) -> jax.Array:
    theta = jnp.abs(jnp.angle(lam))
    return jnp.where(theta > 0.0, 2.0 * math.pi * dt_s / jnp.where(theta > 0.0, theta, 1.0), jnp.inf)


def time_constants(lam: jax.Array, dt_s: float) -> jax.Array:
    """``tau = -dt / ln|lambda|`` in seconds, real ``(N,)`` for complex ``(N,)``.

    ``|lambda| = 1`` gives ``inf`` (no decay), ``lambda = 0`` gives ``0``; ``|lambda| > 1`` gives a
    negative number, the e-folding time of growth.
    """
    _check_dt(dt_s)
    return _time_constants(jnp.asarray(lam), dt_s)


def periods(lam: jax.Array, dt_s: float) -> jax.Array:
    """Oscillation period ``2 pi dt / |theta|`` in seconds, ``inf`` for ``theta = 0``; real ``(N,)``."""
    _check_dt(dt_s)
    return _periods(jnp.asarray(lam), dt_s)


def spectral_radius(lam: jax.Array) -> float:
    """``rho = max |lambda|``; the model is stable when it is below 1 (section III-B)."""
    return float(jnp.max(jnp.abs(jnp.asarray(lam))))


@jax.jit
def _describe(lam: jax.Array, dt_s: jax.Array) -> tuple[jax.Array, ...]:
    # One compiled program per shape: eager ops would compile one by one for every new N.
    return (jnp.real(lam), jnp.imag(lam), jnp.abs(lam), jnp.angle(lam),
            _time_constants(lam, dt_s), _periods(lam, dt_s))


def describe_eigenvalues(lam: jax.Array, dt_s: float) -> dict[str, np.ndarray]:
    """One row per eigenvalue: the numbers a table or a hover shows.

    Returns numpy ``(N,)`` arrays under ``re``, ``im``, ``magnitude``, ``phase_rad`` (signed,
    in ``(-pi, pi]``), ``phase_deg``, ``phase_pi`` (units of pi), ``tau_s`` and ``period_s``.
    """
    _check_dt(dt_s)
    lam = lam if isinstance(lam, jax.Array) else jax.device_put(np.asarray(lam))   # jnp.asarray would compile
    dt = jax.device_put(np.asarray(dt_s, np.finfo(lam.dtype).dtype))
    re, im, mag, phase, tau, per = (np.asarray(a, np.float64) for a in _describe(lam, dt))
    return {"re": re, "im": im, "magnitude": mag, "phase_rad": phase, "phase_deg": np.degrees(phase),
            "phase_pi": phase / math.pi, "tau_s": tau, "period_s": per}


# --------------------------------------------------------------------------- Kolmogorov-Smirnov

def kolmogorov_sf(x: float) -> float:
    """Survival function of the Kolmogorov distribution, ``P(sqrt(n) D_n > x)`` as ``n -> inf``.

    ``Q(x) = 2 sum_k (-1)^(k-1) exp(-2 k^2 x^2)``; for small ``x``, where that series converges
    slowly, the equivalent Jacobi-theta form ``1 - sqrt(2 pi)/x sum_k exp(-(2k-1)^2 pi^2/(8 x^2))``.
    """
    x = float(x)
    if not x > 0.0:
        return 1.0
    if x < 1.18:
        k = np.arange(1, 9, dtype=np.float64)
        terms = np.exp(-((2.0 * k - 1.0) ** 2) * math.pi ** 2 / (8.0 * x * x))
        cdf = math.sqrt(2.0 * math.pi) / x * float(np.sum(terms))
        q = 1.0 - cdf
    else:
        k = np.arange(1, 101, dtype=np.float64)
        q = 2.0 * float(np.sum((-1.0) ** (k - 1.0) * np.exp(-2.0 * k * k * x * x)))
    return min(max(q, 0.0), 1.0)


def ks_uniform(samples, low: float, high: float) -> tuple[float, float]:
    """One-sample KS test of ``samples`` against ``U(low, high)``: ``(D, p)``.

    ``D = sup |F_n - F|``; ``p`` is the asymptotic p-value with Stephens' small-sample factor,
    ``Q((sqrt(n) + 0.12 + 0.11/sqrt(n)) D)``.
    """
    if not high > low:
        raise ValueError(f"high must exceed low (got low={low!r}, high={high!r})")
    x = np.sort(np.asarray(samples, dtype=np.float64).ravel())
    n = x.size
    if n == 0:
        raise ValueError("samples must not be empty")
    cdf = np.clip((x - low) / (high - low), 0.0, 1.0)
    i = np.arange(1, n + 1, dtype=np.float64)
    d = float(max(np.max(i / n - cdf), np.max(cdf - (i - 1.0) / n)))
    sn = math.sqrt(n)
    return d, kolmogorov_sf((sn + 0.12 + 0.11 / sn) * d)


@dataclass(frozen=True)
class RingStats:
    r2: np.ndarray            # |lambda|^2 of each unique eigenvalue, (n,)
    phase: np.ndarray         # phase of each unique eigenvalue in [0, 2 pi), radians, (n,)
    ks_r2: float              # KS statistic of r2 against U(r_min^2, r_max^2)
    p_r2: float               # its asymptotic p-value
    ks_phase: float           # KS statistic of the phase against U(0, max_phase)
    p_phase: float            # its asymptotic p-value
    spectral_radius: float    # max |lambda|


def ring_statistics(lam_unique: jax.Array, r_min: float, r_max: float, max_phase: float) -> RingStats:
    """Test the unique eigenvalues (complex ``(n,)``) against the ring prior of section III-B.

    The ring is uniform in area, so ``|lambda|^2 ~ U(r_min^2, r_max^2)``; the phase is
    ``~ U(0, max_phase)``.
    """
    lam = np.asarray(lam_unique).astype(np.complex128)
    r2 = lam.real ** 2 + lam.imag ** 2
    phase = np.mod(np.angle(lam), 2.0 * math.pi)
    ks_r2, p_r2 = ks_uniform(r2, r_min ** 2, r_max ** 2)
    ks_ph, p_ph = ks_uniform(phase, 0.0, max_phase)
    return RingStats(r2=r2, phase=phase, ks_r2=ks_r2, p_r2=p_r2, ks_phase=ks_ph, p_phase=p_ph,
                     spectral_radius=float(np.sqrt(np.max(r2))))


# --------------------------------------------------------------------------- trajectories

def initial_states(key: jax.Array, n: int, dtype=jnp.complex64) -> jax.Array:
    """``n`` initial states with ``|x0|`` uniform in ``[0.5, 1]`` and a uniform angle, complex ``(n,)``."""
    k_r, k_a = jax.random.split(key)
    real = jnp.finfo(dtype).dtype
    r = 0.5 + 0.5 * jax.random.uniform(k_r, (n,), dtype=real)
    a = 2.0 * math.pi * jax.random.uniform(k_a, (n,), dtype=real)
    return jax.lax.complex(r * jnp.cos(a), r * jnp.sin(a))


@functools.partial(jax.jit, static_argnames=("n_steps", "step_input", "mode"))
def trajectories(lam: jax.Array, x0: jax.Array, n_steps: int, *, step_input: bool = False,
                 mode: str = "auto") -> jax.Array:
    """States ``x_0..x_L`` of ``x_t = lambda x_{t-1} + u_t`` via :func:`linear_recurrence`.

    ``u_t = 0`` (zero input: ``x_t = lambda^t x_0``, Fig. 5) or ``u_t = 1`` (unit step:
    ``x_t = lambda^t x_0 + (1 - lambda^t) / (1 - lambda)``).

    Args:
      lam: complex ``(N,)`` eigenvalues; x0: complex ``(N,)`` initial states, one per eigenvalue.
    Returns:
      complex ``(L+1, N)``.
    """
    x0 = x0.astype(lam.dtype)
    u = (jnp.ones if step_input else jnp.zeros)((n_steps,) + lam.shape, dtype=lam.dtype)
    return linear_recurrence(lam, u, x0, mode=mode)


def step_sizes(states: jax.Array) -> jax.Array:
    """``|x_t - x_{t-1}|`` for t = 1..L: real ``(..., L, N)`` from complex ``(..., L+1, N)``."""
    return jnp.abs(states[..., 1:, :] - states[..., :-1, :])


def step_response(lam: jax.Array, n_steps: int, mode: str = "auto") -> jax.Array:
    """Real part of the unit-step response from rest, normalised by its steady state.

    ``y_t = Re(x_t) / Re(1 / (1 - lambda))`` with ``x_0 = 0``, ``u_t = 1``; ``y -> 1`` for
    ``|lambda| < 1``. Overshoot (``max y > 1``) and ringing grow with the phase. Real ``(L+1, N)``.
    """
    x = trajectories(lam, jnp.zeros_like(lam), n_steps, step_input=True, mode=mode)
    steady = jnp.real(1.0 / (1.0 - lam))
    return jnp.real(x) / steady[None, :]


def overshoot(response: jax.Array) -> jax.Array:
    """``max_t y_t - 1`` of normalised step responses ``(..., L+1, N)``: ``(..., N)``, 0 if none.

    The peak height against the steady state: for a mode with ``|lambda|`` near 1 it is about
    ``|lambda|^(pi / theta) |1 - lambda| / (1 - |lambda| cos theta) - 1``, which rises with the phase
    ``theta`` and then falls again (at ``theta = pi`` the response alternates around its steady state
    ``1 / (1 + |lambda|)``, so its peak ``y_1`` is only ``1 + |lambda|``). It is not a smoothness
    measure; :func:`excess_travel` is.
    """
    return jnp.maximum(jnp.max(response, axis=-2) - 1.0, 0.0)


def excess_travel(response: jax.Array) -> jax.Array:
    """``sum_t |y_t - y_{t-1}| - 1`` of normalised step responses ``(..., L+1, N)``: ``(..., N)``.

    The distance a response travels beyond the direct path from 0 to its steady state 1, in units
    of that path: 0 for a monotone response, growing with every swing. The increments are
    ``Re lambda^(t-1)`` normalised (from rest, ``x_t - x_{t-1} = lambda^(t-1)``), so this is the
    step-response form of the step size ``|x_t - x_{t-1}|`` that the smoothness loss penalises, and
    it grows with the phase up to its largest value at ``theta = pi`` (unlike :func:`overshoot`,
    up to small wiggles as whole swings fit the window). Negative only when the
    response has not yet reached its steady state within the ``L`` steps.
    """
    return jnp.sum(jnp.abs(jnp.diff(response, axis=-2)), axis=-2) - 1.0


def ring_eigenvalues(key: jax.Array, n_unique: int, r_min: float, r_max: float,
                     max_phase: float, dtype=jnp.float32) -> jax.Array:
    """Unique eigenvalues sampled on a ring, complex ``(n_unique,)``.

    The same key gives the same magnitudes and the same phase fractions for every ``max_phase``,
    so rings that differ only in ``max_phase`` differ only in their phases.
    """
    return unique_eigenvalues(*init_eigen_params(key, n_unique, r_min, r_max, max_phase, dtype=dtype))


def mean_step_size_by_phase(key: jax.Array, max_phases: Sequence[float], n_unique: int,
                            r_min: float, r_max: float, x0: jax.Array, n_steps: int, *,
                            step_input: bool = False, mode: str = "auto", dtype=jnp.float32) -> jax.Array:
    """Mean of ``|x_t - x_{t-1}|`` over t = 1..L and the states, for each max phase: real ``(P,)``.

    Each ring is sampled with the same ``key`` (see :func:`ring_eigenvalues`) and every trajectory
    starts from the same ``x0`` (complex ``(n_unique,)``); ``dtype`` is the real dtype of the rings.
    """
    lams = jnp.stack([ring_eigenvalues(key, n_unique, r_min, r_max, float(p), dtype=dtype) for p in max_phases])
    states = jax.vmap(lambda lam: trajectories(lam, x0, n_steps, step_input=step_input, mode=mode))(lams)
    return jnp.mean(step_sizes(states), axis=(-2, -1))


def trend(values, rel_tol: float = 1e-3) -> str:
    """How a sequence ``values (n,)`` moves from first to last, in words: ``"rises"``, ``"falls"``,
    ``"stays flat"``, ``"falls, then rises"`` (one minimum inside), ``"rises, then falls"`` (one maximum
    inside) or ``"goes up and down"``. Steps smaller than ``rel_tol`` of the largest ``|value|`` count as
    flat, so float noise does not turn a rise into a wiggle."""
    y = np.asarray(values, np.float64)
    d = np.diff(y)
    tol = rel_tol * (float(np.max(np.abs(y))) if y.size else 0.0)
    up, down = d > tol, d < -tol
    if not up.any() and not down.any():
        return "stays flat"
    if not down.any():
        return "rises"
    if not up.any():
        return "falls"
    moves = np.sign(d[up | down])
    turns = int(np.count_nonzero(np.diff(moves)))
    if turns == 1:
        return "falls, then rises" if moves[0] < 0 else "rises, then falls"
    return "goes up and down"
