"""Baselines that every complexNDM error is read against, on exactly the model's windows.

- persistence: hold the last measured temperature over the whole window, ``y_t = y_0``.
- linear: ridge-regularised least squares (OLS with a tiny ridge for conditioning) on exponentially
  weighted moving averages (EWMAs) of the inputs, the "OLS" row of the paper's Table III after
  Kirchgässner et al. (2021), made a fair *windowed* estimator:

  * every EWMA runs causally over each whole profile, ``e_t = (1 - a) e_{t-1} + a u_t`` with
    ``a = 2 / (span + 1)`` and ``e_0 = u_0``, so it is known at every step without looking ahead,
    as a deployed estimator would have it;
  * at step ``k = 1..L`` of a window the features are the EWMAs at that step (all ``spans``, the raw
    input is span 1), the same EWMAs at the window's start step (the step of ``y_0``), ``y_0``
    itself, ``y_0 * exp(-k / tau)`` for each ``tau`` of ``decays`` (how fast the start is forgotten)
    and a constant; the target is ``y_t``;
  * it is fitted on the training split's windows (its normal equations summed over chunks of windows)
    and scored on the test split's windows, the same windows the model is scored on.

  Without the window terms (``window_terms=False``) it is Kirchgässner's OLS on EWMAs of the inputs alone.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from complexndm_core.common.files import CheckpointError, save_params
from complexndm_core.common.series import thin_index
from complexndm_core.data.frames import TARGET_COLS, Split, gather_windows
from complexndm_core.model.metrics import TEMPERATURE_SCALE, error_metrics

# EWMA spans in model steps (4 s each at the paper's downsampling): 1 is the raw input; 165 ... 1185
# are Kirchgässner et al.'s 1320 ... 9480 samples at 2 Hz.
SPANS = (1, 8, 32, 165, 420, 795, 1185)
DECAYS = (8.0, 32.0, 128.0)   # steps over which y_0's weight in a window falls by e
RIDGE = 1e-6                  # ridge on the standardised features, relative to the number of rows
LINEAR_FILE = "linear.npz"    # the fitted linear model in a run folder
FIT_WINDOWS = 1024            # at most this many training windows (evenly spaced) fit the linear model


def persistence(y_past: np.ndarray, estimation_length: int, n_targets: int) -> np.ndarray:
    """``y_hat_t = y_0`` for ``t = 1..L``: the last of the past targets, held.

    ``y_past (B, P*n_targets)`` time-major (as :func:`data.gather_windows` returns it)
    -> ``(B, L, n_targets)``.
    """
    y_past = np.asarray(y_past)
    last = y_past[:, -n_targets:]                                   # (B, n_targets) = y_0
    return np.broadcast_to(last[:, None, :], (y_past.shape[0], estimation_length, n_targets)).copy()


def persistence_split(split: Split, prediction_length: int, estimation_length: int) -> tuple[np.ndarray, np.ndarray]:
    """Persistence estimates and truth over every window of ``split``: two ``(n, L, n_targets)``, normalised."""
    y_past, _, y = gather_windows(split.u_all, split.y_all, split.starts, prediction_length, estimation_length)
    return persistence(y_past, estimation_length, y.shape[-1]), y


def persistence_metrics(split: Split, prediction_length: int, estimation_length: int) -> dict:
    """Table III metrics (K) of persistence on ``split``'s windows, the same windows the model is scored on."""
    y_hat, y = persistence_split(split, prediction_length, estimation_length)
    return error_metrics(y_hat * TEMPERATURE_SCALE, y * TEMPERATURE_SCALE, TARGET_COLS)


def persistence_mse_by_target(split: Split, prediction_length: int, estimation_length: int,
                              chunk: int = 4096) -> np.ndarray:
    """Persistence's mean squared error per target over every step of every window of ``split``:
    ``(n_targets,)`` float64, normalised units squared (``mean_{window, k} (y_k - y_0)^2``)."""
    P, L = int(prediction_length), int(estimation_length)
    y_all = np.asarray(split.y_all, np.float64)
    total, n = np.zeros(y_all.shape[1]), 0
    for i in range(0, len(split.starts), chunk):
        s = np.asarray(split.starts[i:i + chunk], np.int64)
        err = y_all[s[:, None] + P + np.arange(L)[None, :]] - y_all[s + P - 1][:, None, :]
        total += np.sum(err ** 2, axis=(0, 1))
        n += err.shape[0] * L
    return total / max(n, 1)


# Config.loss_weights -> the power of persistence's MSE that divides each target's loss (None: equal)
WEIGHT_POWERS = {"equal": None, "persistence": 1.0, "persistence_sqrt": 0.5}


def loss_weights(split: Split, prediction_length: int, estimation_length: int, power: float = 1.0) -> np.ndarray:
    """Per-target loss weights of ``Config.loss_weights`` (not in the paper):
    ``w_j = m_j^-power / mean_i m_i^-power``, ``m_j`` persistence's MSE of target j on ``split``'s
    windows (:func:`persistence_mse_by_target`), ``(n_targets,)`` float64 with mean 1. ``power`` is 1
    for ``persistence`` and 0.5 for ``persistence_sqrt`` (one over persistence's RMSE: a softer
    weighting, between equal weights and the full one).

    With ``power = 1``, in SmoothL1's quadratic range (errors below 100 K) the weighted loss is each
    target's squared error over persistence's on the same windows, so a slow target that persistence
    nearly gets counts as much as a fast one; the mean of 1 keeps the loss's scale (and the learning
    rate's meaning) as with equal weights. A target that persistence gets exactly has ``m_j = 0``: it
    is floored at the smallest positive float64, and takes nearly all the weight.
    """
    m = np.maximum(persistence_mse_by_target(split, prediction_length, estimation_length), np.finfo(np.float64).tiny)
    inv = m ** -float(power)
    return inv / np.mean(inv)


def config_loss_weights(name: str, split: Split, prediction_length: int, estimation_length: int):
    """The loss weights ``Config.loss_weights = name`` gives on the training ``split``: ``(n_targets,)``
    float64 (:func:`loss_weights`), or ``None`` for ``equal``."""
    power = WEIGHT_POWERS[name]
    return None if power is None else loss_weights(split, prediction_length, estimation_length, power)


# --------------------------------------------------------------------------- linear model on EWMAs

def ewma(u: np.ndarray, spans=SPANS) -> np.ndarray:
    """Causal EWMAs of one profile's inputs ``u (T, n)`` -> ``(T, n * len(spans))`` float64, span-major.

    ``e_t = (1 - a) e_{t-1} + a u_t``, ``a = 2 / (span + 1)``, started at ``e_0 = u_0``.
    """
    frame = pd.DataFrame(np.asarray(u, np.float64))
    # pandas' recursive form (adjust=False) is exactly this recurrence, from e_0 = u_0
    return np.concatenate([frame.ewm(span=span, adjust=False).mean().to_numpy() for span in spans], axis=1)


def split_ewma(split: Split, spans=SPANS) -> np.ndarray:
    """:func:`ewma` of every profile of ``split``, each over its own rows: ``(T, n_inputs * len(spans))``."""
    e = np.empty((split.u_all.shape[0], split.u_all.shape[1] * len(spans)))
    for a, b in split.profile_slices.values():
        e[a:b] = ewma(split.u_all[a:b], spans)
    return e


@dataclass(frozen=True)
class LinearModel:
    coef: np.ndarray              # (n_features, n_targets) on the raw features of :func:`linear_features`
    spans: tuple[float, ...]      # EWMA spans, steps
    decays: tuple[float, ...]     # decay constants of y_0's weight, steps
    window_terms: bool            # whether y_0 and the start-step EWMAs are features

    def to_arrays(self) -> dict:
        """Plain arrays (for an npz file)."""
        return {"coef": self.coef, "spans": np.asarray(self.spans, np.float64),
                "decays": np.asarray(self.decays, np.float64), "window_terms": np.asarray(self.window_terms)}

    @classmethod
    def from_arrays(cls, d) -> "LinearModel":
        return cls(coef=np.asarray(d["coef"], np.float64), spans=tuple(float(s) for s in d["spans"]),
                   decays=tuple(float(s) for s in d["decays"]), window_terms=bool(d["window_terms"]))


def y0_rows(starts, P: int) -> np.ndarray:
    """The row of each window's y_0, the last of its ``P`` past steps: ``(B,)`` from ``(B,)`` starts."""
    return np.asarray(starts, np.int64) + P - 1


def linear_features(e_all: np.ndarray, y_all: np.ndarray, starts: np.ndarray, prediction_length: int,
                    estimation_length: int, decays=DECAYS, window_terms: bool = True) -> np.ndarray:
    """Features of every step of every window: ``(B, L, n_features)`` float64.

    ``e_all (T, m)`` EWMAs (:func:`split_ewma`), ``y_all (T, n_targets)``, ``starts (B,)`` window
    starts. Step ``k`` of a window (row ``s + P - 1 + k``) gets ``[e_t, e_start, y_0, y_0 exp(-k/tau)
    for tau in decays, 1]`` (only ``[e_t, 1]`` without ``window_terms``).
    """
    P, L = int(prediction_length), int(estimation_length)
    starts = np.asarray(starts, np.int64)
    rows = starts[:, None] + P + np.arange(L)[None, :]                  # (B, L) estimated rows
    e_t = e_all[rows]                                                   # (B, L, m)
    ones = np.ones(rows.shape + (1,))
    if not window_terms:
        return np.concatenate([e_t, ones], axis=-1)
    t0 = y0_rows(starts, P)
    e0 = np.broadcast_to(e_all[t0][:, None, :], e_t.shape)
    y0 = np.asarray(y_all, np.float64)[t0][:, None, :]                  # (B, 1, n_targets)
    k = np.arange(1, L + 1, dtype=np.float64)[None, :, None]
    decayed = [y0 * np.exp(-k / tau) for tau in decays]
    return np.concatenate([e_t, e0, np.broadcast_to(y0, rows.shape + y0.shape[-1:]), *decayed, ones], axis=-1)


def _split_features(split: Split, starts, P: int, L: int, spans, decays, window_terms: bool, e_all=None):
    e_all = split_ewma(split, spans) if e_all is None else e_all
    x = linear_features(e_all, split.y_all, starts, P, L, decays, window_terms)
    y = np.asarray(split.y_all, np.float64)[np.asarray(starts)[:, None] + P + np.arange(L)[None, :]]
    return x, y


def normal_equations(e_all: np.ndarray, y_all: np.ndarray, starts: np.ndarray, prediction_length: int,
                     estimation_length: int, decays=DECAYS, window_terms: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``x^T x (n_features, n_features)`` and ``x^T y (n_features, n_targets)``, float64, of the
    features :func:`linear_features` over the windows ``starts`` and their targets ``y_t``, without
    the ``(B L, n_features)`` design matrix.

    Of the features, ``[e_t, y_0 exp(-k/tau)]`` change along a window (``v``, per step) and
    ``[e_start, y_0, 1]`` do not (``c``, per window), so with ``S_b = sum_k v_bk``:
    ``v^T v = sum_bk v_bk v_bk^T``, ``v^T c = sum_b S_b c_b^T``, ``c^T c = L sum_b c_b c_b^T``,
    ``c^T y = sum_b c_b (sum_k y_bk)^T``. Only ``v^T v`` and ``v^T y`` run over every step, on about half
    the columns (82 of 157 with the default spans and decays): a quarter of the products.
    """
    P, L = int(prediction_length), int(estimation_length)
    starts = np.asarray(starts, np.int64)
    rows = starts[:, None] + P + np.arange(L)[None, :]                  # (B, L) estimated rows
    y_all = np.asarray(y_all, np.float64)
    y = y_all[rows]                                                     # (B, L, n_targets)
    m, nt = e_all.shape[1], y_all.shape[1]
    if window_terms:
        t0 = y0_rows(starts, P)
        y0 = y_all[t0]                                                  # (B, n_targets)
        k = np.arange(1, L + 1, dtype=np.float64)
        decay = np.exp(-k[:, None] / np.asarray(decays, np.float64)[None, :])        # (L, n_decays)
        decayed = decay[None, :, :, None] * y0[:, None, None, :]            # (B, L, n_decays, n_targets)
        v = np.concatenate([e_all[rows], decayed.reshape(len(starts), L, -1)], axis=-1)   # (B, L, n_v)
        c = np.concatenate([e_all[t0], y0, np.ones((len(starts), 1))], axis=1)            # (B, n_c)
        # positions in linear_features' columns [e_t, e_start, y_0, decayed..., 1]
        v_at = np.r_[np.arange(m), 2 * m + nt + np.arange(nt * len(decays))]
        c_at = np.r_[m + np.arange(m + nt), 2 * m + nt * (1 + len(decays))]
    else:
        v, c = e_all[rows], np.ones((len(starts), 1))
        v_at, c_at = np.arange(m), np.array([m])
    flat = v.reshape(-1, v.shape[-1])
    v_sum = v.sum(axis=1)                                               # (B, n_v)
    vc = v_sum.T @ c
    xtx = np.empty((len(v_at) + len(c_at),) * 2)
    xtx[np.ix_(v_at, v_at)] = flat.T @ flat
    xtx[np.ix_(v_at, c_at)] = vc
    xtx[np.ix_(c_at, v_at)] = vc.T
    xtx[np.ix_(c_at, c_at)] = L * (c.T @ c)
    xty = np.empty((len(v_at) + len(c_at), nt))
    xty[v_at] = flat.T @ y.reshape(-1, nt)
    xty[c_at] = c.T @ y.sum(axis=1)
    return xtx, xty


def fit_linear(split: Split, prediction_length: int, estimation_length: int, spans=SPANS, decays=DECAYS,
               window_terms: bool = True, ridge: float = RIDGE, max_windows: int = FIT_WINDOWS,
               chunk: int = 256) -> LinearModel:
    """Least squares of ``y_t`` on :func:`linear_features` over ``split``'s windows (at most
    ``max_windows``, evenly spaced), with ``ridge * rows`` added to the standardised normal
    equations (the constant is not penalised). Normalised units in and out.

    Its cost is the EWMAs over the split's rows (linear in them) and :func:`normal_equations` over
    at most ``max_windows`` windows, in chunks of ``chunk`` (a fixed cost)."""
    P, L = prediction_length, estimation_length
    starts = np.asarray(split.starts)
    if len(starts) > max_windows:
        starts = starts[thin_index(len(starts), max_windows)]
    e_all = split_ewma(split, spans)
    parts = [normal_equations(e_all, split.y_all, starts[i:i + chunk], P, L, decays, window_terms)
             for i in range(0, len(starts), chunk)]
    xtx, xty = sum(p[0] for p in parts), sum(p[1] for p in parts)
    n = len(starts) * L
    scale = np.sqrt(np.maximum(np.diag(xtx) / n, np.finfo(np.float64).tiny))   # RMS of each feature
    a = xtx / np.outer(scale, scale)
    pen = np.full(len(scale), ridge * n)
    pen[-1] = 0.0                                                       # the constant column
    coef = np.linalg.lstsq(a + np.diag(pen), xty / scale[:, None], rcond=None)[0] / scale[:, None]
    return LinearModel(coef=coef, spans=tuple(spans), decays=tuple(decays), window_terms=window_terms)


def predict_linear(model: LinearModel, split: Split, prediction_length: int, estimation_length: int,
                   starts=None) -> tuple[np.ndarray, np.ndarray]:
    """Linear estimates and truth over ``split``'s windows (or ``starts``): two ``(n, L, n_targets)``, normalised."""
    starts = split.starts if starts is None else starts
    x, y = _split_features(split, starts, prediction_length, estimation_length, model.spans, model.decays,
                           model.window_terms)
    return x @ model.coef, y


def save_linear(path, model: LinearModel) -> None:
    """Write ``model`` to an npz file (atomically)."""
    save_params(path, model.to_arrays())


def load_linear(path) -> LinearModel:
    """Read a model written by :func:`save_linear`; ``CheckpointError`` when the file is not one."""
    try:
        with np.load(path, allow_pickle=False) as d:
            return LinearModel.from_arrays({k: d[k] for k in ("coef", "spans", "decays", "window_terms")})
    except (OSError, KeyError, ValueError) as e:
        raise CheckpointError(f"{path} is not a saved linear baseline ({e})") from e


def metrics_of(y_hat: np.ndarray, y: np.ndarray) -> dict:
    """Table III metrics (K) of normalised estimates against normalised truth."""
    return error_metrics(np.asarray(y_hat) * TEMPERATURE_SCALE, np.asarray(y) * TEMPERATURE_SCALE, TARGET_COLS)


def baseline_estimates(model: LinearModel, test: Split, prediction_length: int,
                       estimation_length: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{"persistence": (y_hat, y), "linear": (y_hat, y)}`` over every window of ``test``, each
    ``(n, L, n_targets)`` normalised."""
    P, L = prediction_length, estimation_length
    return {"persistence": persistence_split(test, P, L), "linear": predict_linear(model, test, P, L)}


def baseline_metrics(train: Split | None, test: Split, prediction_length: int, estimation_length: int,
                     model: LinearModel | None = None) -> tuple[dict, LinearModel]:
    """``{"persistence": metrics, "linear": metrics}`` on ``test``'s windows, and the linear model
    (fitted on ``train`` unless given)."""
    model = fit_linear(train, prediction_length, estimation_length) if model is None else model
    est = baseline_estimates(model, test, prediction_length, estimation_length)
    return {name: metrics_of(*pair) for name, pair in est.items()}, model


def skill(rmse_K: float, persistence_rmse_K: float) -> float:
    """``1 - RMSE / RMSE_persistence``: 0 is persistence, 1 is perfect, < 0 worse than persistence."""
    return 1.0 - rmse_K / persistence_rmse_K if persistence_rmse_K > 0 else float("nan")


def profile_baselines(model: LinearModel, u: np.ndarray, y: np.ndarray, prediction_length: int,
                      estimation_length: int, starts: np.ndarray) -> dict[str, np.ndarray]:
    """Both baselines over one whole normalised profile ``u (T, n)``, ``y (T, 4)``, windows ``starts``
    laid out as the model's (later windows only fill what is still empty): ``{"persistence", "linear"}``,
    each ``(T, 4)`` normalised with NaN where no window estimates."""
    P, L = prediction_length, estimation_length
    split = Split(u_all=np.asarray(u), y_all=np.asarray(y), starts=np.asarray(starts, np.int64),
                  profile_ids=np.zeros(len(starts), np.int64), profile_slices={0: (0, len(u))})
    windows = {"persistence": persistence_split(split, P, L)[0],
               "linear": predict_linear(model, split, P, L)[0]}
    out = {}
    for name, w in windows.items():
        full = np.full((len(u), y.shape[1]), np.nan)
        for i, s in enumerate(split.starts):
            sl = slice(s + P, s + P + L)
            empty = np.isnan(full[sl, 0])
            full[sl][empty] = w[i][empty]
        out[name] = full
    return out
