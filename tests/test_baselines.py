import numpy as np

from complexndm_core.baselines import persistence, persistence_metrics
from complexndm_core.data import Split


def _split(y_all):
    n = y_all.shape[0]
    return Split(u_all=np.zeros((n, 10), np.float32), y_all=y_all.astype(np.float32),
                 starts=np.array([0, 3]), profile_ids=np.array([1, 1]), profile_slices={1: (0, n)})


def test_persistence_holds_the_last_past_temperature_by_hand():
    # P = 2, L = 3, 4 targets; window 0 covers rows 0..4, its y_0 is row 1.
    y_all = np.arange(8 * 4, dtype=np.float64).reshape(8, 4) / 100.0
    split = _split(y_all)
    y_past = np.stack([y_all[0:2].reshape(-1), y_all[3:5].reshape(-1)])
    got = persistence(y_past, 3, 4)
    assert got.shape == (2, 3, 4)
    np.testing.assert_array_equal(got[0], np.tile(y_all[1], (3, 1)))
    np.testing.assert_array_equal(got[1], np.tile(y_all[4], (3, 1)))
    # by hand: window 0 estimates rows 2..4 with row 1, so each error is 4*(t - 1) / 100 per target
    # in normalised units, i.e. 4, 8, 12 K after scaling by 100; window 1: rows 5..7 with row 4, same.
    m = persistence_metrics(split, 2, 3)
    errs = np.array([4.0, 8.0, 12.0] * 2)
    np.testing.assert_allclose(m["test_rmse_K"], np.sqrt(np.mean(errs ** 2)), rtol=1e-5)
    np.testing.assert_allclose(m["test_linf_K"], 12.0, rtol=1e-5)
    for name in ("pm", "stator_yoke", "stator_tooth", "stator_winding"):
        np.testing.assert_allclose(m["per_target"][name]["rmse_K"], np.sqrt(np.mean(errs ** 2)), rtol=1e-5)
