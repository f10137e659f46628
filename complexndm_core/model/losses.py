"""Losses of complexNDM (paper section III-D and IV-C)."""
from __future__ import annotations

import jax
import jax.numpy as jnp


def smooth_l1(x: jax.Array, beta: float = 1.0) -> jax.Array:
    """Elementwise SmoothL1 (Huber) of ``x`` against 0: ``0.5 x^2/beta`` if ``|x| < beta``, else ``|x| - beta/2``."""
    ax = jnp.abs(x)
    return jnp.where(ax < beta, 0.5 * x * x / beta, ax - 0.5 * beta)


# eq. 9: l_inf = l(y_hat, y)
def inference_loss(y_hat: jax.Array, y: jax.Array, weights: jax.Array | None = None) -> jax.Array:
    """SmoothL1 between estimates and truth ``(..., L, T)``, summed over targets (each times its
    weight, ``weights (T,)``, where given: ``Config.loss_weights``, not in the paper), averaged over
    batch and time."""
    err = smooth_l1(y_hat - y)
    if weights is not None:
        err = err * weights.reshape((1,) * (err.ndim - 1) + weights.shape)
    return jnp.mean(jnp.sum(err, axis=-1))


def smooth_l1_of_modulus(dr: jax.Array, di: jax.Array) -> jax.Array:
    """``SmoothL1(|d|, 0)`` written on ``|d|^2``, so its gradient is finite where ``d = 0`` (``|d|`` is
    not differentiable there): ``0.5 |d|^2`` below 1, ``|d| - 0.5`` above, the same function."""
    sq = dr * dr + di * di
    return jnp.where(sq < 1.0, 0.5 * sq, jnp.sqrt(jnp.maximum(sq, 1.0)) - 0.5)


# eq. 9: sum_t l(|x_t - x_{t-1}|, 0)
def smoothness_sum(dr: jax.Array, di: jax.Array) -> jax.Array:
    """``sum SmoothL1(|d|, 0)`` over state differences ``d = x_t - x_{t-1}`` given as real and
    imaginary parts (any equal shapes): the smoothness loss before its mean. Every form of the
    smoothness loss (complex, pairs, and the fused scan of ``model.fused_losses``) calls it."""
    return jnp.sum(smooth_l1_of_modulus(dr, di))


# eq. 9: l_smth = (1/n) sum_t l(|x_t - x_{t-1}|, 0)
def smoothness_loss(states: jax.Array) -> jax.Array:
    """``mean SmoothL1(|x_t - x_{t-1}|, 0)`` over batch, time and state, for complex ``(..., L+1, N)`` states."""
    d = states[..., 1:, :] - states[..., :-1, :]
    return smoothness_sum(jnp.real(d), jnp.imag(d)) / d.size


# eq. 9: l_smth
def smoothness_loss_pairs(x0: tuple, xs: tuple) -> jax.Array:
    """:func:`smoothness_loss` for the model's time-major pairs: ``x0`` each ``(..., N)``, ``xs`` each
    ``(L, ..., N)``. The first step and the rest are summed apart, so no shifted copy is made."""
    (x0r, x0i), (xr, xi) = x0, xs
    first = smoothness_sum(xr[0] - x0r, xi[0] - x0i)
    rest = smoothness_sum(xr[1:] - xr[:-1], xi[1:] - xi[:-1])
    return (first + rest) / xr.size


# eq. 9: Q l_inf^detached / l_smth^detached
def smoothness_weight(l_inf: jax.Array, l_smth: jax.Array, q) -> jax.Array:
    """``Q stopgrad(l_inf / l_smth)``, the weight of ``l_smth`` in paper eq. 9; zero where ``Q = 0``
    (so that a vanishing ``l_smth`` cannot turn ``0 * inf`` into NaN). ``q`` may be traced."""
    scale = jax.lax.stop_gradient(l_inf / jnp.maximum(l_smth, jnp.finfo(l_smth.dtype).tiny))
    return jnp.where(q > 0, q * scale, jnp.zeros_like(scale))


# eq. 9: l_total = l_inf + Q (l_inf^detached / l_smth^detached) l_smth
def total_loss(l_inf: jax.Array, l_smth: jax.Array, q) -> jax.Array:
    """``l_inf + Q * stopgrad(l_inf / l_smth) * l_smth`` (paper eq. 9), the only eq. 9: ``q`` a
    Python float or a traced scalar (one compilation serves every ``Q``); a Python ``Q = 0`` gives
    ``l_inf`` without tracing the smoothness term's gradient."""
    if isinstance(q, (int, float)) and q == 0:
        return l_inf
    return l_inf + smoothness_weight(l_inf, l_smth, q) * l_smth
