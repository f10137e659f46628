"""The diagonal linear recurrence ``x_t = lambda * x_{t-1} + u_t`` (paper eqs. 4 and 10).

Every mode returns all hidden states ``x_0..x_L`` and agrees with the others to float tolerance:

* ``serial``:   ``jax.lax.scan`` over time on real and imaginary parts (fastest on a CPU).
* ``parallel``: ``jax.lax.associative_scan`` with the diagonal binary operator (paper IV-F);
  lambda is broadcast over the batch, never tiled to ``(..., L, N)``.
* ``auto``:     serial on a CPU, parallel on an accelerator.
"""
from __future__ import annotations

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


def _serial(lam: jax.Array, u: jax.Array, x0: jax.Array) -> jax.Array:
    us = _time_major(u)
    lam = lam.reshape((1,) * (x0.ndim - 1) + lam.shape)   # broadcast over batch dims
    lr, li = jnp.real(lam), jnp.imag(lam)

    def step(carry, u_t):
        xr, xi = carry
        xr, xi = lr * xr - li * xi + jnp.real(u_t), lr * xi + li * xr + jnp.imag(u_t)
        return (xr, xi), (xr, xi)

    _, (xr, xi) = jax.lax.scan(step, (jnp.real(x0), jnp.imag(x0)), us)
    return jax.lax.complex(xr, xi)                      # (L, ..., N)


def _parallel(lam: jax.Array, u: jax.Array, x0: jax.Array) -> jax.Array:
    us = _time_major(u)
    lam_b = lam.reshape((1,) * (x0.ndim - 1) + lam.shape)
    us = us.at[0].add(lam_b * x0)                       # fold x0 into the first input
    length = us.shape[0]
    a = jnp.broadcast_to(lam, (length,) + (1,) * (us.ndim - 2) + lam.shape)   # (L, 1.., N)
    _, xs = jax.lax.associative_scan(binary_operator_diag, (a, us), axis=0)
    return xs                                            # (L, ..., N)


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
    xs = _serial(lam, u, x0) if mode == "serial" else _parallel(lam, u, x0)
    return jnp.concatenate([x0[..., None, :], jnp.moveaxis(xs, 0, -2)], axis=-2)
