"""The complexNDM model (paper eq. 8, Fig. 2): MLP encoders with complex output layers,
a diagonal complex recurrence and a real read-out.

    x_0 = f0([y_{1-P}, ..., y_0])            complex (..., N)
    x_t = lambda * x_{t-1} + fu(u_t)         complex (..., N), t = 1..L
    y_t = Re(C x_t)                          real    (..., 4)

Not in the paper, off in ``Config()``: an exact start (``Config.exact_start``, :func:`exact_start`),
which makes the estimate at k = 0 the measured ``y_0``, either by moving ``x_0`` (``project``) or
by reading out ``y_0 + Re(C (x_t - x_0))`` (``offset``); and a linear path in ``f0``
(``Config.f0_linear``): ``x_0 = f0(y_past) + y_past (W_re + i W_im)``.

Two forms: :func:`literal_forward` is eq. 8 as the paper writes it, in complex arithmetic, one
function per line of the equation (the readable reference, which the tests compare against);
:func:`forward_pairs` and :func:`fused_losses` are what training runs, on (re, im) pairs.

Every trainable leaf is real (``v_log``, ``theta_log``, the real and imaginary kernels and
biases), so Adam's second moments are right (see STYLE.md's pitfalls).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from complexndm_core.model.config import Config
from complexndm_core.model.eigen import eigenvalues, init_eigen_params
from complexndm_core.model.losses import smooth_l1, smoothness_sum
from complexndm_core.model.recurrence import lam_pairs, resolve_mode, scan_pairs


def _glorot(key, n_in: int, n_out: int) -> jax.Array:
    """Glorot-uniform kernel ``(n_in, n_out)`` (Keras' default, as in the paper's code)."""
    limit = math.sqrt(6.0 / (n_in + n_out))
    return jax.random.uniform(key, (n_in, n_out), jnp.float32, -limit, limit)


def init_mlp(key, n_in: int, n_hidden: int, n_layers: int, n_out: int) -> dict:
    """A Swish MLP ``n_in -> n_hidden (x n_layers) -> complex n_out``."""
    keys = jax.random.split(key, n_layers + 2)
    hidden, width = [], n_in
    for i in range(n_layers):
        hidden.append({"w": _glorot(keys[i], width, n_hidden), "b": jnp.zeros((n_hidden,), jnp.float32)})
        width = n_hidden
    out = {
        "w_re": _glorot(keys[-2], width, n_out),
        "w_im": _glorot(keys[-1], width, n_out),
        "b_re": jnp.zeros((n_out,), jnp.float32),
        "b_im": jnp.zeros((n_out,), jnp.float32),
    }
    return {"hidden": hidden, "out": out}


def mlp_features(p: dict, x: jax.Array) -> jax.Array:
    """The Swish hidden layers: real ``(M, n_in)`` -> real ``(M, n_hidden)``; 2-D so each layer is one matmul."""
    for layer in p["hidden"]:
        x = jax.nn.swish(x @ layer["w"] + layer["b"][None, :])
    return x


# eq. 8 (text below it): the complex output layer w x + b of f_0 and f_u, P^{-1} merged into w, b
def complex_dense(o: dict, h: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The complex output layer on real features ``(M, n_hidden)``: ``(re, im)``, each ``(M, n_out)``."""
    return h @ o["w_re"] + o["b_re"][None, :], h @ o["w_im"] + o["b_im"][None, :]


def mlp_pairs(p: dict, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """An encoder MLP (``f0`` or ``fu``) on real ``(M, n_in)``: ``(re, im)``, each ``(M, n_out)``. With a
    linear path (``p["lin"]``: ``Config.f0_linear``, not in the paper) ``x (W_re + i W_im)`` is added."""
    re, im = complex_dense(p["out"], mlp_features(p, x))
    if "lin" in p:
        re, im = re + x @ p["lin"]["w_re"], im + x @ p["lin"]["w_im"]
    return re, im


def steady_terms(lr: jax.Array, li: jax.Array, ur: jax.Array, ui: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(1 - lambda) fu(u)`` on pairs (``Config.steady_fu``, not in the paper): each mode's input term
    scaled so that ``fu(u)`` is its steady state and lambda only sets how fast it gets there."""
    shape = (1,) * (ur.ndim - 1) + ur.shape[-1:]       # lambda (..., N) against terms (..., L, B, N)
    gr, gi = (1.0 - lr).reshape(shape), (-li).reshape(shape)
    return gr * ur - gi * ui, gr * ui + gi * ur


def init_params(key: jax.Array, config: Config) -> dict:
    """All parameters of a complexNDM, real leaves only (8,032 at ``Config()``)."""
    k_eig, k_f0, k_fu, k_cr, k_ci = jax.random.split(key, 5)
    v_log, theta_log = init_eigen_params(k_eig, config.n_unique, config.r_min, config.r_max, config.max_phase)
    n = config.n_state
    fu = init_mlp(k_fu, config.n_inputs, config.hidden_size, config.hidden_layers, n)
    if config.scale_fu_init:
        # LRU-style: a state with |lambda| near 1 sums ~1/(1-|lambda|^2) inputs, so start its input
        # term smaller by sqrt(1-|lambda|^2) and every state starts with a comparable size.
        gamma = jnp.sqrt(1.0 - jnp.abs(eigenvalues(v_log, theta_log)) ** 2)
        fu["out"] = {k: v * (gamma[None, :] if v.ndim == 2 else gamma) for k, v in fu["out"].items()}
    n_past = config.prediction_length * config.n_targets
    f0 = init_mlp(k_f0, n_past, config.hidden_size, config.hidden_layers, n)
    if config.steady_fu:        # a marker without values: the forward passes scale fu's terms by (1 - lambda)
        fu["steady"] = jnp.zeros((0,), jnp.float32)
    if config.f0_linear:        # starts at zero: the start is the paper's f0 until the path learns
        f0["lin"] = {"w_re": jnp.zeros((n_past, n), jnp.float32), "w_im": jnp.zeros((n_past, n), jnp.float32)}
    return {
        "v_log": v_log,        # (n_state/2,) log of -ln|lambda|
        "theta_log": theta_log,  # (n_state/2,) log of the phase
        "f0": f0,
        "fu": fu,
        "C": {"w_re": _glorot(k_cr, n, config.n_targets), "w_im": _glorot(k_ci, n, config.n_targets)},
    }


def count_params(params) -> int:
    """Number of real scalars in ``params``."""
    return int(sum(x.size for x in jax.tree_util.tree_leaves(params)))


# eq. 8: y_t = Re(C x_t)
def readout_pairs(params: dict, xr: jax.Array, xi: jax.Array) -> jax.Array:
    """``Re(C x) = xr Cr - xi Ci``: ``(..., N)`` pairs -> real ``(..., n_targets)``."""
    n = xr.shape[-1]
    y = xr.reshape((-1, n)) @ params["C"]["w_re"] - xi.reshape((-1, n)) @ params["C"]["w_im"]
    return y.reshape(xr.shape[:-1] + y.shape[-1:])


def exact_start(params: dict, y_past: jax.Array, x0r: jax.Array, x0i: jax.Array, start: str, gain=None):
    """The start that keeps ``y_0`` (not in the paper; ``Config.exact_start``): ``(x0r, x0i, offset)``.

    * ``off``: eq. 8, ``x_0 = f0(y_past)`` as it is; ``offset`` is ``None``.
    * ``project``: ``x_0`` moved by the least change that makes ``Re(C x_0) = y_0``:
      ``x_0 + s conj(C)^T`` with ``s = (y_0 - Re(C x_0)) G^-1``, ``G = Re(C^H C) = Cr^T Cr + Ci^T Ci``
      (``(T, T)``, ``T = n_targets``); the start then fades as ``lambda^t`` through the recurrence.
    * ``offset``: ``x_0`` as it is and ``y_t = y_0 + Re(C (x_t - x_0))``: ``offset = y_0 - Re(C x_0)``
      ``(..., T)`` is added to every read-out of the window, so the start is held, as persistence holds it.

    Args: ``y_past (..., P*T)`` (``y_0`` is its last ``T`` values), ``x0r``, ``x0i`` ``(..., N)``; ``gain``
    ``G^-1 (T, T)`` computed beforehand (:func:`start_gain`), for a program without a linear solve (an
    exported observer): ``s = residual G^-1``, the solve's result to float rounding.
    """
    if start == "off":
        return x0r, x0i, None
    cr, ci = params["C"]["w_re"], params["C"]["w_im"]
    residual = y_past[..., -cr.shape[1]:] - readout_pairs(params, x0r, x0i)     # (..., T)
    if start == "offset":
        return x0r, x0i, residual
    flat = residual.reshape((-1, cr.shape[1]))
    s = jnp.linalg.solve(cr.T @ cr + ci.T @ ci, flat.T).T if gain is None else flat @ gain   # (M, T)
    shape = x0r.shape
    return x0r + (s @ cr.T).reshape(shape), x0i - (s @ ci.T).reshape(shape), None


def start_gain(params: dict) -> jax.Array:
    """``G^-1 = Re(C^H C)^-1 = (Cr^T Cr + Ci^T Ci)^-1`` ``(T, T)``: :func:`exact_start`'s ``project``
    without a solve in the program that starts the model."""
    cr, ci = params["C"]["w_re"], params["C"]["w_im"]
    return jnp.linalg.inv(cr.T @ cr + ci.T @ ci)


# eq. 8: x_0 = f_0(y_{1-n..0}), x_t = Lambda x_{t-1} + f_u(u_t), y_t = Re(C x_t)
def forward_pairs(params: dict, y_past: jax.Array, u: jax.Array, mode: str, start: str = "off"):
    """The model on (re, im) pairs, time-major inside: what training runs.

    Args: ``y_past (..., P*n_targets)``, ``u (..., L, n_inputs)``; ``mode`` concrete
    (``recurrence.CONCRETE_MODES``: the caller resolved ``auto``); ``start`` see :func:`exact_start`.
    Returns ``(y, x0, xs)``: ``y (..., L, n_targets)``, ``x0 = (re, im)`` each ``(..., N)`` and
    ``xs = (re, im)`` each ``(L, ..., N)`` (time-major states ``x_1..x_L``).
    """
    batch = y_past.shape[:-1]
    n_state = params["C"]["w_re"].shape[0]
    x0r, x0i = mlp_pairs(params["f0"], y_past.reshape((-1, y_past.shape[-1])))
    x0r, x0i = x0r.reshape(batch + (n_state,)), x0i.reshape(batch + (n_state,))
    x0r, x0i, offset = exact_start(params, y_past, x0r, x0i, start)
    ut = jnp.moveaxis(u, -2, 0)                                    # (L, ..., n_inputs): small
    ur, ui = mlp_pairs(params["fu"], ut.reshape((-1, ut.shape[-1])))
    ur, ui = ur.reshape(ut.shape[:-1] + (n_state,)), ui.reshape(ut.shape[:-1] + (n_state,))
    lr, li = lam_pairs(eigenvalues(params["v_log"], params["theta_log"]), len(batch))
    if "steady" in params["fu"]:
        ur, ui = steady_terms(lr, li, ur, ui)
    xr, xi = scan_pairs(mode, lr, li, ur, ui, x0r, x0i)
    y = jnp.moveaxis(readout_pairs(params, xr, xi), 0, -2)
    if offset is not None:
        y = y + offset[..., None, :]
    return y, (x0r, x0i), (xr, xi)


def _block(length: int) -> int:
    """Steps per block of the fused scan: the largest of 4, 2, 1 that divides ``length``."""
    return next(t for t in (4, 2, 1) if length % t == 0)


# eq. 8 and eq. 9's l_inf and l_smth in one scan
def fused_losses(params: dict, y_past: jax.Array, u: jax.Array, y: jax.Array, start: str = "off",
                 weights: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """``(l_inf, l_smth)`` of :func:`losses.inference_loss` (with per-target ``weights (T,)`` when
    given) and :func:`losses.smoothness_loss` in one serial scan that also runs ``fu``, the read-out
    (with :func:`exact_start`'s ``start``) and both losses inside each block of steps.

    Nothing of size ``(B, L, ...)`` is ever stored: the scan body is rematerialised
    (``jax.checkpoint``) in the backward pass, so each block's work stays in cache. It is the
    fastest training step on a CPU; the result equals the unfused path to float rounding.

    Args: ``y_past (B, P*n_targets)``, ``u (B, L, n_inputs)``, ``y (B, L, n_targets)``; one batch axis.
    """
    B, L = u.shape[0], u.shape[1]
    n = params["C"]["w_re"].shape[0]
    T = _block(L)
    x0r, x0i = mlp_pairs(params["f0"], y_past)
    x0r, x0i, offset = exact_start(params, y_past, x0r, x0i, start)
    if offset is not None:                       # y_hat + offset - y = y_hat - (y - offset): shift the truth
        y = y - offset[:, None, :]
    lr, li = lam_pairs(eigenvalues(params["v_log"], params["theta_log"]), 1)
    ub = jnp.moveaxis(u, 1, 0).reshape((L // T, T * B, u.shape[-1]))
    yb = jnp.moveaxis(y, 1, 0).reshape((L // T, T * B, y.shape[-1]))

    @jax.checkpoint
    def block(carry, inp):
        xr, xi, s_inf, s_smth = carry
        u_b, y_b = inp
        br, bi = mlp_pairs(params["fu"], u_b)
        br, bi = br.reshape((T, B, n)), bi.reshape((T, B, n))
        if "steady" in params["fu"]:
            br, bi = steady_terms(lr, li, br, bi)
        outs_r, outs_i = [], []
        for k in range(T):                       # x_t = x_{t-1} + d_t, d_t = (lam - 1) x_{t-1} + fu(u_t)
            dr = (lr - 1.0) * xr - li * xi + br[k]
            di = (lr - 1.0) * xi + li * xr + bi[k]
            xr, xi = xr + dr, xi + di
            s_smth = s_smth + smoothness_sum(dr, di)
            outs_r.append(xr)
            outs_i.append(xi)
        y_hat = readout_pairs(params, jnp.concatenate(outs_r), jnp.concatenate(outs_i))
        err = smooth_l1(y_hat - y_b)
        s_inf = s_inf + jnp.sum(err if weights is None else err * weights[None, :])
        return (xr, xi, s_inf, s_smth), None

    zero = jnp.zeros((), x0r.dtype)
    (_, _, s_inf, s_smth), _ = jax.lax.scan(block, (x0r, x0i, zero, zero), (ub, yb))
    return s_inf / (B * L), s_smth / (B * L * n)


# eq. 8
def apply_model(params: dict, y_past: jax.Array, u: jax.Array, config: Config, mode: str | None = None):
    """Run a complexNDM.

    Args:
      y_past: ``(..., prediction_length * n_targets)`` past normalised temperatures, time-major.
      u:      ``(..., L, n_inputs)`` normalised control inputs.
      mode:   recurrence mode; defaults to ``config.mode``, ``auto`` resolved here at ``L`` (the top of
              this path: :func:`forward_pairs` takes a concrete mode).
    Returns:
      ``(y, states)``: ``y (..., L, n_targets)`` and all hidden states ``(..., L+1, n_state)``, complex.
    """
    mode = resolve_mode(mode or config.mode, u.shape[-2])
    y, (x0r, x0i), (xr, xi) = forward_pairs(params, y_past, u, mode, config.exact_start)
    x0 = jax.lax.complex(x0r, x0i)[..., None, :]
    xs = jnp.moveaxis(jax.lax.complex(xr, xi), 0, -2)
    return y, jnp.concatenate([x0, xs], axis=-2)


# --------------------------------------------------------------------------- eq. 8 as written

# f(x) = W_out swish(W_k ... swish(W_1 x + b_1) ... + b_k) + b_out,  W_out, b_out complex
# eq. 8: f_0 and f_u, complex-valued
def complex_mlp(p: dict, x: jax.Array) -> jax.Array:
    """An encoder MLP (``f0`` or ``fu``) on an array of any rank: real ``(..., n_in)`` -> complex
    ``(..., n_out)``, its output layer one complex matrix ``W_re + i W_im``; with ``p["lin"]``
    (``Config.f0_linear``) plus the linear path ``x (W_re + i W_im)``."""
    h = x
    for layer in p["hidden"]:
        h = jax.nn.swish(h @ layer["w"] + _row(layer["b"], h.ndim))
    o = p["out"]
    w = jax.lax.complex(o["w_re"], o["w_im"])
    out = h.astype(w.dtype) @ w + _row(jax.lax.complex(o["b_re"], o["b_im"]), h.ndim)
    if "lin" in p:
        out = out + x.astype(w.dtype) @ jax.lax.complex(p["lin"]["w_re"], p["lin"]["w_im"])
    return out


def _row(v: jax.Array, ndim: int) -> jax.Array:
    """``(n,)`` -> ``(1, ..., 1, n)`` of ``ndim`` dims (explicit: rank promotion may be off)."""
    return v.reshape((1,) * (ndim - 1) + v.shape)


# y_t = Re(C x_t)
# eq. 8: y_t = Re(C x_t)
def readout(params: dict, x: jax.Array) -> jax.Array:
    """Complex states ``(..., N)`` -> real estimates ``(..., n_targets)``."""
    return jnp.real(x @ jax.lax.complex(params["C"]["w_re"], params["C"]["w_im"]))


# x_0 + (y_0 - Re(C x_0)) Re(C^H C)^-1 conj(C)^T: the least change of x_0 with Re(C x_0) = y_0
def projected_start(params: dict, y_past: jax.Array, x0: jax.Array) -> jax.Array:
    """``exact_start="project"`` in complex arithmetic: complex ``(..., N)`` -> ``(..., N)``."""
    c = jax.lax.complex(params["C"]["w_re"], params["C"]["w_im"])     # (N, T)
    residual = y_past[..., -c.shape[1]:] - readout(params, x0)         # (..., T)
    s = jnp.linalg.solve(jnp.real(jnp.conj(c).T @ c), residual.reshape((-1, c.shape[1])).T).T
    return x0 + (s.astype(c.dtype) @ jnp.conj(c).T).reshape(x0.shape)


# x_0 = f0(y_{1-P}, ..., y_0);  x_t = lambda x_{t-1} + fu(u_t), t = 1..L
# eq. 8: x_0 = f_0(y_{1-n..0}), x_t = Lambda x_{t-1} + f_u(u_t)
def literal_states(params: dict, y_past: jax.Array, u: jax.Array, start: str = "off") -> jax.Array:
    """Every hidden state ``x_0..x_L``, complex ``(..., L+1, N)``, by a loop over time.

    Args: ``y_past (..., P*n_targets)``, ``u (..., L, n_inputs)``; ``start="project"`` moves ``x_0``
    (:func:`projected_start`); the other starts keep it."""
    lam = eigenvalues(params["v_log"], params["theta_log"])           # (N,) complex
    x0 = complex_mlp(params["f0"], y_past)                             # (..., N)
    if start == "project":
        x0 = projected_start(params, y_past, x0)
    fu = jnp.moveaxis(complex_mlp(params["fu"], u), -2, 0)             # (L, ..., N)
    if "steady" in params["fu"]:                                       # (1 - lambda) fu(u_t)
        fu = _row(1.0 - lam, fu.ndim) * fu
    lam = _row(lam, x0.ndim)

    def step(x_prev, fu_t):
        x_t = lam * x_prev + fu_t
        return x_t, x_t

    _, xs = jax.lax.scan(step, x0, fu)
    return jnp.concatenate([x0[..., None, :], jnp.moveaxis(xs, 0, -2)], axis=-2)


# eq. 8, or with start="offset" y_t = y_0 + Re(C (x_t - x_0))
def literal_forward(params: dict, y_past: jax.Array, u: jax.Array, start: str = "off") -> tuple[jax.Array, jax.Array]:
    """Eq. 8 as written: ``(y (..., L, n_targets), states (..., L+1, N))``, what :func:`apply_model`
    returns in every mode, to float rounding (``start``: see :func:`exact_start`)."""
    states = literal_states(params, y_past, u, start)
    y = readout(params, states[..., 1:, :])
    if start == "offset":
        y0 = y_past[..., -y.shape[-1]:]
        y = y0[..., None, :] + y - readout(params, states[..., :1, :])
    return y, states
