"""The diagonal linear recurrence ``x_t = lambda * x_{t-1} + u_t`` (paper eqs. 4 and 10).

Every mode returns all hidden states ``x_0..x_L`` and agrees with the others to float tolerance:

* ``serial``:   ``jax.lax.scan`` over time on real and imaginary parts (fastest on a CPU).
* ``parallel``: ``jax.lax.associative_scan`` with the diagonal binary operator (paper IV-F);
  lambda is broadcast over the batch, never tiled to ``(..., L, N)``.
* ``auto``:     serial on a CPU, parallel on an accelerator.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

MODES = ("auto", "parallel", "serial")


def resolve_mode(mode: str, length: int | None = None, platform: str | None = None) -> str:
    """Turn ``auto`` into a concrete mode for the default (or given) JAX platform."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)} (got {mode!r})")
    if mode != "auto":
        return mode
    platform = platform or jax.default_backend()
    return "serial" if platform == "cpu" else "parallel"


def binary_operator_diag(left, right):
    """Compose two affine maps ``x -> a x + b`` of a diagonal recurrence: first ``left``, then ``right``."""
    a_l, b_l = left
    a_r, b_r = right
    return a_r * a_l, a_r * b_l + b_r


def _time_major(u: jax.Array) -> jax.Array:
    return jnp.moveaxis(u, -2, 0)                      # (..., L, N) -> (L, ..., N)


def _serial(lam: jax.Array, us: jax.Array, x0: jax.Array) -> jax.Array:
    lam = lam.reshape((1,) * (x0.ndim - 1) + lam.shape)   # broadcast over batch dims
    lr, li = jnp.real(lam), jnp.imag(lam)

    def step(carry, u_t):
        xr, xi = carry
        xr, xi = lr * xr - li * xi + jnp.real(u_t), lr * xi + li * xr + jnp.imag(u_t)
        return (xr, xi), (xr, xi)

    _, (xr, xi) = jax.lax.scan(step, (jnp.real(x0), jnp.imag(x0)), us)
    return jax.lax.complex(xr, xi)                      # (L, ..., N)


def _parallel(lam: jax.Array, us: jax.Array, x0: jax.Array) -> jax.Array:
    lam_b = lam.reshape((1,) * (x0.ndim - 1) + lam.shape)
    us = us.at[0].add(lam_b * x0)                       # fold x0 into the first input
    length = us.shape[0]
    a = jnp.broadcast_to(lam, (length,) + (1,) * (us.ndim - 2) + lam.shape)   # (L, 1.., N)
    _, xs = jax.lax.associative_scan(binary_operator_diag, (a, us), axis=0)
    return xs                                            # (L, ..., N)


def _scan(mode: str, lam, us, x0):
    return _serial(lam, us, x0) if mode == "serial" else _parallel(lam, us, x0)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _states(mode: str, lam: jax.Array, us: jax.Array, x0: jax.Array) -> jax.Array:
    """Time-major states ``x_1..x_L`` ``(L, ..., N)`` for time-major inputs ``us (L, ..., N)``."""
    return _scan(mode, lam, us, x0)


def _states_fwd(mode, lam, us, x0):
    xs = _scan(mode, lam, us, x0)
    return xs, (lam, xs, x0)


def _states_bwd(mode, res, g):
    """The adjoint of a diagonal recurrence is the same recurrence run backwards in time:
    ``a_t = g_t + lam a_{t+1}``, and then ``du_t = a_t``, ``dx0 = lam a_1``,
    ``dlam = sum_t x_{t-1} a_t`` (JAX's convention: cotangents are not conjugated)."""
    lam, xs, x0 = res
    a = _scan(mode, lam, g[::-1], jnp.zeros_like(x0))[::-1]          # (L, ..., N)
    lam_b = lam.reshape((1,) * (x0.ndim - 1) + lam.shape)
    d_x0 = lam_b * a[0]
    x_prev = jnp.concatenate([x0[None], xs[:-1]], axis=0)
    d_lam = jnp.sum((x_prev * a).reshape((-1, lam.shape[-1])), axis=0)
    return d_lam, a, d_x0


_states.defvjp(_states_fwd, _states_bwd)


def linear_recurrence(lam: jax.Array, u: jax.Array, x0: jax.Array, mode: str = "parallel") -> jax.Array:
    """All states of ``x_t = lam * x_{t-1} + u_t``, t = 1..L.

    Args:
      lam: complex ``(N,)`` diagonal of the state matrix.
      u:   complex ``(..., L, N)`` input terms ``f_u(u_t)``.
      x0:  complex ``(..., N)`` initial states.
      mode: ``"parallel"``, ``"serial"`` or ``"auto"``.
    Returns:
      complex ``(..., L+1, N)`` states with ``states[..., 0, :] == x0``.
    """
    mode = resolve_mode(mode, u.shape[-2])
    dtype = jnp.result_type(lam, u, x0)
    lam, u, x0 = lam.astype(dtype), u.astype(dtype), jnp.broadcast_to(x0, u.shape[:-2] + u.shape[-1:]).astype(dtype)
    if u.shape[-2] == 0:
        return x0[..., None, :]
    xs = _states(mode, lam, _time_major(u), x0)
    return jnp.concatenate([x0[..., None, :], jnp.moveaxis(xs, 0, -2)], axis=-2)
