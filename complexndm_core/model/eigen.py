"""Eigenvalue parameterisation and ring initialisation (paper section III-B, III-C).

``lambda = exp(-exp(v_log) + i exp(theta_log))``: the magnitude ``exp(-exp(v_log))`` lies in
(0, 1) for every finite ``v_log`` (Theorem 1), and the phase ``exp(theta_log)`` is positive.

Two documented guards make the float32 model exactly stable:
* ``exp(v_log)`` is floored at ``V_MIN = 2**-20`` so ``|lambda| <= exp(-2**-20) < 1`` even when
  ``exp(-exp(v_log))`` would round to 1.0 (time constants up to about a million steps remain).
* ``exp(theta_log)`` is capped at ``2*pi`` so a huge ``theta_log`` cannot overflow to ``inf``
  and make ``cos``/``sin`` NaN; a phase beyond one full turn is aliasing anyway.
Inside these bounds the formula is the paper's to the letter.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

V_MIN = 2.0 ** -20
MAX_PHASE = 2.0 * math.pi          # the largest phase bound: theta is stored as log(theta), clamped here
THETA_LOG_MAX = math.log(MAX_PHASE)


def valid_max_phase(max_phase: float) -> bool:
    """The phase bound's one rule: ``0 < max_phase <= 2 pi`` (a log needs it positive; beyond a full
    turn the clamp at :data:`THETA_LOG_MAX` would change the prior)."""
    return math.isfinite(max_phase) and 0.0 < max_phase <= MAX_PHASE


def check_ring(r_min: float, r_max: float, max_phase: float) -> None:
    """Raise ``ValueError`` naming the parameter when a ring setting is invalid."""
    if not (math.isfinite(r_min) and r_min >= 0.0):
        raise ValueError(f"r_min must be >= 0 (got {r_min!r})")
    if not (math.isfinite(r_max) and r_max <= 1.0):
        raise ValueError(f"r_max must be <= 1 (got {r_max!r})")
    if not r_min < r_max:
        raise ValueError(f"r_min must be smaller than r_max (got r_min={r_min!r}, r_max={r_max!r})")
    if not valid_max_phase(max_phase):
        raise ValueError(f"max_phase must be in (0, 2π] rad, since the phase is stored as a log (got {max_phase!r})")


# section III-B (below eq. 8): v = -log(u1 (r_max^2 - r_min^2) + r_min^2) / 2, theta = Phi u2
def init_eigen_params(key: jax.Array, n_unique: int, r_min: float, r_max: float, max_phase: float,
                      dtype=jnp.float32) -> tuple[jax.Array, jax.Array]:
    """Sample ``n_unique`` eigenvalues uniformly on the ring ``r_min <= |lambda| <= r_max``
    with phase in ``(0, max_phase]`` (paper section III-B).

    ``v = -0.5 log(u1 (r_max^2 - r_min^2) + r_min^2)``, ``theta = max_phase * u2``, with
    ``u1, u2 ~ U(0, 1)``; ``|lambda|^2`` is then uniform on ``[r_min^2, r_max^2]``, which is the
    uniform density on the ring's area. ``u2`` is drawn from ``(0, 1]`` so ``log(theta)`` is finite.

    Returns ``(v_log, theta_log)``, real arrays of shape ``(n_unique,)``.
    """
    if not (isinstance(n_unique, int) and n_unique > 0):
        raise ValueError(f"n_unique must be a positive integer (got {n_unique!r})")
    check_ring(r_min, r_max, max_phase)
    k_mag, k_phase = jax.random.split(key)
    u1 = jax.random.uniform(k_mag, (n_unique,), dtype=dtype)
    u2 = 1.0 - jax.random.uniform(k_phase, (n_unique,), dtype=dtype)  # (0, 1]
    r2 = u1 * (r_max ** 2 - r_min ** 2) + r_min ** 2
    v = -0.5 * jnp.log(jnp.maximum(r2, jnp.finfo(dtype).tiny))
    v_log = jnp.log(jnp.maximum(v, V_MIN))
    theta_log = jnp.log(max_phase * u2)
    return v_log.astype(dtype), theta_log.astype(dtype)


# section III-B and Theorem 1: lambda = exp(-v + i theta) with v = exp(v_bar), theta = exp(theta_bar).
# Jitted: called on saved parameters outside any trace (a run's rows, its snapshots), one program per
# shape compiles once, where eager ops would compile one by one; inside a trace it is inlined.
@jax.jit
def unique_eigenvalues(v_log: jax.Array, theta_log: jax.Array) -> jax.Array:
    """The ``n_unique`` eigenvalues ``exp(-nu + i theta)``, ``nu = max(exp(v_log), V_MIN)`` (so
    ``|lambda| < 1``) and ``theta = exp(min(theta_log, THETA_LOG_MAX))``; complex ``(n_unique,)``."""
    nu = jnp.maximum(jnp.exp(v_log), V_MIN)
    theta = jnp.exp(jnp.minimum(theta_log, THETA_LOG_MAX))
    r = jnp.exp(-nu)
    return jax.lax.complex(r * jnp.cos(theta), r * jnp.sin(theta))


# eq. 5: Lambda = diag(lambda, conj(lambda))
@jax.jit
def eigenvalues(v_log: jax.Array, theta_log: jax.Array) -> jax.Array:
    """All ``2*n_unique`` eigenvalues ordered ``[lambda, conj(lambda)]``, complex ``(2*n_unique,)``."""
    lam = unique_eigenvalues(v_log, theta_log)
    return jnp.concatenate([lam, jnp.conj(lam)])
