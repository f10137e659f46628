"""Baselines that every complexNDM error is read against, on exactly the model's windows.

- persistence: hold the last measured temperature over the whole window, ``y_t = y_0``.
"""
from __future__ import annotations

import numpy as np

from complexndm_core.data import TARGET_COLS, Split, gather_windows
from complexndm_core.metrics import TEMPERATURE_SCALE, error_metrics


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
