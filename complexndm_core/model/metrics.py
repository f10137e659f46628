"""Test metrics in physical units, as the paper's Table III reports them."""
from __future__ import annotations

import numpy as np

TEMPERATURE_SCALE = 100.0  # normalised temperature * 100 = degrees C (and an error of 1 = 100 K)


def error_metrics(y_hat_c: np.ndarray, y_c: np.ndarray, target_names) -> dict:
    """RMSE (K), MSE (K^2) and max abs error l_inf (K), overall and per target.

    Args: ``y_hat_c``, ``y_c`` of shape ``(..., n_targets)`` in degrees C (or K).
    """
    err = np.asarray(y_hat_c, np.float64) - np.asarray(y_c, np.float64)
    err = err.reshape(-1, err.shape[-1])

    def three(e):
        mse = float(np.mean(e ** 2))
        return {"rmse_K": float(np.sqrt(mse)), "mse_K2": mse, "linf_K": float(np.max(np.abs(e)))}

    overall = three(err)
    return {
        "test_rmse_K": overall["rmse_K"],
        "test_mse_K2": overall["mse_K2"],
        "test_linf_K": overall["linf_K"],
        "per_target": {name: three(err[:, i]) for i, name in enumerate(target_names)},
    }


def rmse_by_step(y_hat_c: np.ndarray, y_c: np.ndarray) -> np.ndarray:
    """RMSE (K) at each step k inside the window, per target: ``(L, n_targets)``.

    Args: ``y_hat_c``, ``y_c`` of shape ``(n_windows, L, n_targets)`` in degrees C (or K); row
    ``k - 1`` is step k of every window (k = 1 is the first estimated step after the past).
    """
    err = np.asarray(y_hat_c, np.float64) - np.asarray(y_c, np.float64)
    if err.ndim != 3:
        raise ValueError(f"rmse_by_step needs (n_windows, L, n_targets) arrays, got shape {err.shape}")
    return np.sqrt(np.mean(err ** 2, axis=0))
