"""Error by step k inside the window (``horizon``): the curves and the summary block."""
import json

import numpy as np
import pytest

from complexndm_core.data import baselines, horizon
from complexndm_core.data.frames import TARGET_COLS, Split
from complexndm_core.model.metrics import rmse_by_step

P, L = 2, 70


def _stairs_split(n_windows=5, seed=0):
    """Noiseless targets that stand still for two rows, then move: ``y[2j] == y[2j + 1]``. Windows
    start at odd rows, so (P = 2) each window's y_0 is row 2j and its step k = 1 is row 2j + 1."""
    rng = np.random.default_rng(seed)
    steps = rng.normal(size=(40 + L, 4)) * 0.01
    y = np.repeat(np.cumsum(steps, axis=0), 2, axis=0)[: 2 * (40 + L)]
    n = y.shape[0]
    starts = 1 + 2 * np.arange(n_windows) * 3                     # odd: y_0 at an even row
    assert starts.max() + P + L <= n
    return Split(u_all=rng.normal(size=(n, 10)).astype(np.float32), y_all=y.astype(np.float32),
                 starts=starts.astype(np.int64), profile_ids=np.zeros(n_windows, np.int64),
                 profile_slices={0: (0, n)})


def test_persistence_is_exact_at_the_first_step_where_the_truth_has_not_moved():
    split = _stairs_split()
    curves = horizon.errors_by_step({"persistence": baselines.persistence_split(split, P, L)})
    c = curves["persistence"]
    assert c.shape == (L, 4)
    assert np.all(c[0] == 0.0)                                    # exactly: y_1 == y_0 in every window
    assert np.all(c[1:] > 0.0)                                    # and not after it (the stairs move)


def test_the_block_is_rmse_by_step_of_the_arrays_at_the_chosen_steps():
    split = _stairs_split()
    rng = np.random.default_rng(1)
    pers = baselines.persistence_split(split, P, L)
    y = pers[1]
    model = (y + rng.normal(size=y.shape).astype(np.float32) * 0.01, y)
    linear = baselines.fit_linear(split, P, L, max_windows=5)
    out = horizon.compare_on_windows(model[0], y, linear, split, P, L)
    block = out["by_step"]
    assert block["k"] == [1, 8, 32, 64, L]
    lin_hat, _ = baselines.predict_linear(linear, split, P, L)
    arrays = {"model": model[0], "persistence": pers[0], "linear": lin_hat}
    for name, y_hat in arrays.items():
        ref = rmse_by_step(np.asarray(y_hat, np.float64) * 100.0, np.asarray(y, np.float64) * 100.0)
        np.testing.assert_allclose(out["curves"][name], ref, rtol=1e-12)
        for i, t in enumerate(TARGET_COLS):
            np.testing.assert_allclose(block["rmse_K"][name][t], ref[[k - 1 for k in block["k"]], i], rtol=1e-12)
    # the block's baselines' metrics are those of baselines.metrics_of on the same windows
    assert out["baselines"]["persistence"]["test_rmse_K"] == pytest.approx(
        baselines.metrics_of(*pers)["test_rmse_K"], rel=1e-12)


def test_a_by_hand_error_gives_its_rmse_at_each_step():
    # two windows, L = 3, one target error of (3, 4) K at k = 2 and 0 elsewhere: RMSE sqrt((9+16)/2)
    y = np.zeros((2, 3, 4))
    y_hat = y.copy()
    y_hat[0, 1, 0], y_hat[1, 1, 0] = 0.03, 0.04
    c = horizon.errors_by_step({"m": (y_hat, y)})["m"]
    np.testing.assert_allclose(c[:, 0], [0.0, np.sqrt(12.5), 0.0], atol=1e-12)
    assert horizon.by_step_block({"m": c})["k"] == [1, 3]          # 8, 32, 64 lie past L = 3


def test_estimators_on_other_windows_are_refused():
    y = np.zeros((2, 3, 4))
    with pytest.raises(ValueError, match="not on the same windows"):
        horizon.errors_by_step({"a": (y, y), "b": (y, y + 1.0)})


def test_the_curve_file_holds_every_step_as_json(tmp_path):
    c = {"model": np.arange(12.0).reshape(3, 4)}
    path = tmp_path / horizon.CURVES_FILE
    horizon.write_curves(path, c)
    d = json.loads(path.read_text())
    assert d["k"] == [1, 2, 3]
    assert d["rmse_K"]["model"]["stator_yoke"] == [1.0, 5.0, 9.0]
