import numpy as np
import pytest

from complexndm_core.model.metrics import error_metrics, rmse_by_step


def test_rmse_by_step_by_hand():
    # two windows of three steps, two targets: errors chosen so each step's RMSE is known
    y = np.zeros((2, 3, 2))
    y_hat = np.array([[[3.0, 0.0], [1.0, 2.0], [0.0, 0.0]],
                      [[4.0, 0.0], [1.0, -2.0], [0.0, 6.0]]])
    got = rmse_by_step(y_hat, y)
    want = np.array([[np.sqrt((9 + 16) / 2), 0.0], [1.0, 2.0], [0.0, np.sqrt(36 / 2)]])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_rmse_by_step_pools_to_the_overall_rmse():
    rng = np.random.default_rng(0)
    y_hat, y = rng.normal(size=(5, 7, 4)), rng.normal(size=(5, 7, 4))
    per_step = rmse_by_step(y_hat, y)
    overall = error_metrics(y_hat, y, list("abcd"))
    # the mean of the squared per-step RMSEs is the MSE of the whole windows
    assert np.mean(per_step ** 2) == pytest.approx(overall["test_mse_K2"], rel=1e-12)
    for i, name in enumerate("abcd"):
        assert np.sqrt(np.mean(per_step[:, i] ** 2)) == pytest.approx(overall["per_target"][name]["rmse_K"], rel=1e-12)


def test_rmse_by_step_rejects_flat_arrays():
    with pytest.raises(ValueError, match="n_windows, L, n_targets"):
        rmse_by_step(np.zeros((3, 4)), np.zeros((3, 4)))
