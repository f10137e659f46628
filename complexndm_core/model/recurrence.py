"""The diagonal linear recurrence ``x_t = lambda * x_{t-1} + u_t`` (paper eq. 8; the
parallel scan computes its unrolled form, eqs. 4 and 7).

Every mode returns all hidden states ``x_0..x_L`` and agrees with the others to float tolerance:

* ``serial``:   ``jax.lax.scan`` over time (fastest on a CPU).
* ``parallel``: ``jax.lax.associative_scan`` with the diagonal binary operator (paper IV-F);
  lambda is broadcast over the batch, never tiled to ``(..., L, N)``.
* ``fused``:    for the bare recurrence the same as ``serial``; in the model's training step it
  also runs the input encoder, the read-out and the losses inside each step of the scan
  (``model.fused_losses``), so no ``(B, L, ...)`` array is stored: the fastest mode on a CPU at
  large batches.
* ``auto``:     the fastest mode for the platform, length and batch: the nearest entry of
  ``mode_table.json`` (measured by ``complexndm bench --write-table``); without one, fused on a CPU
  and parallel on an accelerator.

Internally the recurrence runs on real and imaginary parts kept apart, time-major
(``(L, ..., N)``), which is what the model's training step uses: no complex array and no large
transpose is ever made there. Its gradient is the adjoint recurrence, the same recurrence run
backwards in time with ``conj(lambda)`` (a ``jax.custom_vjp``), rather than autodiff through the scan.
"""
from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp

MODES = ("auto", "parallel", "serial", "fused")
CONCRETE_MODES = MODES[1:]        # what a scan runs: "auto" is resolved once, where a path starts
TABLE_FILE = Path(__file__).with_name("mode_table.json")   # the committed table of the fastest mode


@functools.lru_cache(maxsize=1)
def table_rows() -> dict:
    """``mode_table.json`` as written (``{platform: {"entries", "measured_on", "run"}}``), ``{}``
    when absent or unreadable."""
    try:
        raw = json.loads(TABLE_FILE.read_text())
    except (OSError, ValueError):
        return {}
    return {plat: row for plat, row in raw.items() if isinstance(row, dict)} if isinstance(raw, dict) else {}


@functools.lru_cache(maxsize=1)
def mode_table() -> dict:
    """``{platform: {(length, batch): entry}}`` measured by the benchmark (empty when absent or
    unreadable); each entry ``{"length", "batch", "mode"`` (the fastest, ties by the compile:
    ``speed.report.pick_mode``), ``"step_ms": {mode: ms}}`` and, where measured, ``"compile_s"`` and
    ``"lower_s"`` per mode."""
    try:
        return {plat: {(int(e["length"]), int(e["batch"])): e for e in row.get("entries", [])
                       if e.get("mode") in CONCRETE_MODES} for plat, row in table_rows().items()}
    except (AttributeError, KeyError, TypeError, ValueError):
        return {}


def nearest_entry(length: int, batch: int | None, platform: str) -> dict | None:
    """The table's entry for ``platform`` nearest to ``(length, batch)``: the smallest
    ``|log2(L / L_e)| + |log2(B / B_e)|`` (the batch term left out where ``batch`` is ``None``),
    ties to the larger length and batch; ``None`` without entries."""
    row = mode_table().get(platform, {})
    if not row or not length:
        return None
    dist = lambda key: (abs(math.log2(length / key[0])) + (abs(math.log2(batch / key[1])) if batch else 0.0),
                        -key[0], -key[1])
    return row[min(row, key=dist)]


def mode_choice(mode: str, length: int | None = None, batch: int | None = None,
                platform: str | None = None) -> tuple[str, str]:
    """``(concrete mode, why)``: ``mode`` itself when it is concrete; ``auto`` -> the fastest mode of
    the table's entry nearest to ``length`` and ``batch`` (windows per step on one device) for the
    default (or given) JAX platform, else fused on a CPU and parallel elsewhere."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)} (got {mode!r})")
    if mode != "auto":
        return mode, f"{mode} as set"
    platform = platform or jax.default_backend()
    entry = nearest_entry(length, batch, platform) if length is not None else None
    if entry is None:
        default = "fused" if platform == "cpu" else "parallel"
        return default, f"auto: {default}, the default on {platform} (no measured step time in mode_table.json)"
    times = ", ".join(f"{m} {ms:.3g}" for m, ms in sorted(entry.get("step_ms", {}).items(), key=lambda t: t[1]))
    return entry["mode"], (f"auto: {entry['mode']}, the fastest measured on {platform} at L = {entry['length']}, "
                           f"batch {entry['batch']} (ms a step: {times}; within 5 %, the shortest compile)")


def resolve_mode(mode: str, length: int | None = None, batch: int | None = None, platform: str | None = None) -> str:
    """Turn ``auto`` into a concrete mode for the default (or given) JAX platform, length and batch
    (:func:`mode_choice`)."""
    return mode_choice(mode, length, batch, platform)[0]


# eq. 4 and eq. 7: composing two steps of the unrolled recurrence
def binary_operator_diag(left, right):
    """Compose two affine maps ``x -> a x + b`` of a diagonal recurrence, first ``left`` then
    ``right``, on (re, im) pairs: ``(a_r a_l, a_r b_l + b_r)``."""
    (alr, ali, blr, bli), (arr, ari, brr, bri) = left, right
    return (arr * alr - ari * ali, arr * ali + ari * alr,
            arr * blr - ari * bli + brr, arr * bli + ari * blr + bri)


# eq. 8: x_t = Lambda x_{t-1} + f_u(u_t), one step
def step_pairs(lr, li, xr, xi, ur, ui):
    """One step of the recurrence on (re, im) pairs: ``(re, im)`` of ``lambda * x + u``, every argument
    broadcastable to the states' shape ``(..., N)``."""
    return lr * xr - li * xi + ur, lr * xi + li * xr + ui


def _serial(lr, li, ur, ui, x0r, x0i, reverse=False):
    def step(carry, u_t):
        xr, xi = step_pairs(lr, li, *carry, *u_t)
        return (xr, xi), (xr, xi)

    _, (xr, xi) = jax.lax.scan(step, (x0r, x0i), (ur, ui), reverse=reverse)
    return xr, xi


def _parallel(lr, li, ur, ui, x0r, x0i, reverse=False):
    first = -1 if reverse else 0
    ur = ur.at[first].add(lr * x0r - li * x0i)          # fold x0 into the first input
    ui = ui.at[first].add(lr * x0i + li * x0r)
    shape = (ur.shape[0],) + lr.shape
    a = (jnp.broadcast_to(lr, shape), jnp.broadcast_to(li, shape))   # (L, 1.., N): never tiled over batch
    _, _, xr, xi = jax.lax.associative_scan(binary_operator_diag, (*a, ur, ui), reverse=reverse, axis=0)
    return xr, xi


def _run(mode, *args, reverse=False):
    return (_parallel if mode == "parallel" else _serial)(*args, reverse=reverse)


# eq. 8: x_t = Lambda x_{t-1} + f_u(u_t), Lambda diagonal
@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def scan_pairs(mode: str, lr, li, ur, ui, x0r, x0i):
    """States ``x_1..x_L`` of the recurrence on (re, im) pairs, time-major.

    Args:
      lr, li: ``(1.., N)`` real and imaginary part of lambda, with a 1 for every batch axis.
      ur, ui: ``(L, ..., N)`` inputs.  x0r, x0i: ``(..., N)`` initial states.
    ``mode`` is concrete (:data:`CONCRETE_MODES`; ``fused`` scans serially here): the caller resolved
    ``auto`` at the top of its path (:func:`resolve_mode`). Returns ``(xr, xi)``, each ``(L, ..., N)``.
    """
    if mode not in CONCRETE_MODES:
        raise ValueError(f"scan_pairs needs a concrete mode, one of {', '.join(CONCRETE_MODES)} (got {mode!r}): "
                         "resolve 'auto' with resolve_mode where the path starts")
    return _run(mode, lr, li, ur, ui, x0r, x0i)


def _scan_pairs_fwd(mode, lr, li, ur, ui, x0r, x0i):
    xr, xi = _run(mode, lr, li, ur, ui, x0r, x0i)
    return (xr, xi), (lr, li, x0r, x0i, xr, xi)


def _scan_pairs_bwd(mode, res, g):
    """Adjoint: ``a_t = g_t + conj(lam) a_{t+1}``; then ``du_t = a_t``, ``dx0 = conj(lam) a_1`` and
    ``dlam = sum_t conj-pairing of x_{t-1} with a_t`` (real parts: ``sum xr' ar + xi' ai``,
    imaginary: ``sum xr' ai - xi' ar``)."""
    lr, li, x0r, x0i, xr, xi = res
    gr, gi = g
    zeros = jnp.zeros_like(x0r)
    ar, ai = _run(mode, lr, -li, gr, gi, zeros, zeros, reverse=True)
    d_x0r = lr * ar[0] + li * ai[0]
    d_x0i = lr * ai[0] - li * ar[0]
    # x_{t-1} for t = 1..L is x0 then xs[:-1]; split the sums so no shifted copy is made
    red = tuple(range(ar.ndim - 1))
    s_r = jnp.sum(xr[:-1] * ar[1:] + xi[:-1] * ai[1:], axis=red) + jnp.sum(x0r * ar[0] + x0i * ai[0], axis=red[:-1])
    s_i = jnp.sum(xr[:-1] * ai[1:] - xi[:-1] * ar[1:], axis=red) + jnp.sum(x0r * ai[0] - x0i * ar[0], axis=red[:-1])
    return s_r.reshape(lr.shape), s_i.reshape(li.shape), ar, ai, d_x0r, d_x0i


scan_pairs.defvjp(_scan_pairs_fwd, _scan_pairs_bwd)


def lam_pairs(lam: jax.Array, batch_ndim: int) -> tuple[jax.Array, jax.Array]:
    """``(re, im)`` of lambda ``(N,)`` reshaped to ``(1,)*batch_ndim + (N,)`` for broadcasting."""
    shape = (1,) * batch_ndim + lam.shape
    return jnp.real(lam).reshape(shape), jnp.imag(lam).reshape(shape)


# eq. 8: x_t = Lambda x_{t-1} + f_u(u_t); parallel mode: its unrolled form, eq. 4 and eq. 7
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
    lam, u = lam.astype(dtype), u.astype(dtype)
    x0 = jnp.broadcast_to(x0, u.shape[:-2] + u.shape[-1:]).astype(dtype)
    if u.shape[-2] == 0:
        return x0[..., None, :]
    lr, li = lam_pairs(lam, x0.ndim - 1)
    us = jnp.moveaxis(u, -2, 0)
    xr, xi = scan_pairs(mode, lr, li, jnp.real(us), jnp.imag(us), jnp.real(x0), jnp.imag(x0))
    xs = jnp.moveaxis(jax.lax.complex(xr, xi), 0, -2)
    return jnp.concatenate([x0[..., None, :], xs], axis=-2)
