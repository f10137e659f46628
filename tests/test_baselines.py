import numpy as np
import pytest

from complexndm_core.data.baselines import persistence, persistence_metrics
from complexndm_core.data.frames import Split
from complexndm_core.model.config import LOSS_WEIGHTS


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


# --------------------------------------------------------------------------- linear model on EWMAs

from complexndm_core.data import baselines as bl  # noqa: E402


def _linear_system_split(rng, lengths, spans, w, c):
    """Profiles of random inputs whose targets are exactly ``W^T ewma(u) + c`` (a noise-free linear system)."""
    us, ys, slices, offset = [], [], {}, 0
    for pid, n in enumerate(lengths):
        u = rng.uniform(-1, 1, (n, 10)).cumsum(axis=0) / 10.0     # slow, as the bench's inputs
        us.append(u)
        ys.append(bl.ewma(u, spans) @ w + c)
        slices[pid] = (offset, offset + n)
        offset += n
    u_all, y_all = np.concatenate(us), np.concatenate(ys)
    starts = np.concatenate([np.arange(a, b - 2 - 6 + 1) for a, b in slices.values()])
    return Split(u_all=u_all, y_all=y_all, starts=starts, profile_ids=np.zeros(len(starts), np.int64),
                 profile_slices=slices)


def test_ewma_is_the_causal_recursion():
    rng = np.random.default_rng(1)
    u = rng.normal(size=(50, 3))
    got = bl.ewma(u, (1, 4))
    a = 2.0 / 5.0
    e = u[0].copy()
    ref = [e.copy()]
    for t in range(1, 50):
        e = (1 - a) * e + a * u[t]
        ref.append(e.copy())
    np.testing.assert_allclose(got[:, :3], u, rtol=1e-12)          # span 1 is the raw input
    np.testing.assert_allclose(got[:, 3:], np.array(ref), rtol=1e-12)


def test_ols_on_ewma_features_recovers_a_noise_free_linear_system_exactly():
    rng = np.random.default_rng(0)
    spans = (1, 4, 16)
    w = rng.normal(size=(10 * len(spans), 4))
    c = rng.normal(size=4)
    train = _linear_system_split(rng, (300, 200), spans, w, c)
    test = _linear_system_split(rng, (150,), spans, w, c)
    # Kirchgaessner's OLS on EWMAs alone: the coefficients themselves come back
    m = bl.fit_linear(train, 2, 6, spans=spans, window_terms=False, ridge=0.0)
    np.testing.assert_allclose(m.coef[:-1], w, atol=1e-7)
    np.testing.assert_allclose(m.coef[-1], c, atol=1e-7)
    # with the window terms (y_0 is then collinear with the start EWMAs): exact estimates on new profiles
    m = bl.fit_linear(train, 2, 6, spans=spans, ridge=0.0)
    y_hat, y = bl.predict_linear(m, test, 2, 6)
    np.testing.assert_allclose(y_hat, y, atol=1e-7)
    # a saved model reads back the same
    assert bl.LinearModel.from_arrays(m.to_arrays()).coef.tolist() == m.coef.tolist()


def test_linear_features_at_a_window_step_by_hand():
    e_all = np.arange(20.0).reshape(10, 2)
    y_all = np.arange(10.0).reshape(10, 1) * 10
    x = bl.linear_features(e_all, y_all, np.array([1]), 2, 3, decays=(2.0,))
    # window starting at row 1, P = 2: y_0 is row 2, steps k = 1..3 are rows 3..5
    k = 2
    np.testing.assert_allclose(x[0, k - 1], [*e_all[4], *e_all[2], 20.0, 20.0 * np.exp(-k / 2.0), 1.0])


def test_loss_weights_are_one_over_persistence_mse_by_hand():
    # target j rises by a_j a row, so persistence misses by a_j * k at step k of every window:
    # MSE_j = a_j^2 * (1 + 4 + 9) / 3 (L = 3), and w_j = (1 / MSE_j) / mean_i (1 / MSE_i).
    a = np.array([0.01, 0.02, 0.05, 0.1])
    y_all = np.arange(8, dtype=np.float64)[:, None] * a[None, :]
    split = _split(y_all)                                        # windows at rows 0 and 3, P = 2
    np.testing.assert_allclose(bl.persistence_mse_by_target(split, 2, 3), a ** 2 * 14 / 3, rtol=1e-6)
    inv = 1.0 / (a ** 2 * 14 / 3)
    w = bl.loss_weights(split, 2, 3)
    np.testing.assert_allclose(w, inv / inv.mean(), rtol=1e-6)
    assert w.mean() == pytest.approx(1.0)
    # chunking does not change them
    np.testing.assert_allclose(bl.persistence_mse_by_target(split, 2, 3, chunk=1), a ** 2 * 14 / 3, rtol=1e-6)


@pytest.mark.parametrize("window_terms", [True, False])
def test_normal_equations_equal_the_design_matrixs_in_float64(window_terms):
    # the reference builds the whole (B L, n_features) design matrix and multiplies it out
    rng = np.random.default_rng(3)
    e_all, y_all = rng.normal(size=(400, 6)), rng.normal(size=(400, 4)).astype(np.float32)
    starts, P, L, decays = np.array([0, 5, 6, 90, 300]), 3, 17, (2.0, 9.0)
    x = bl.linear_features(e_all, y_all, starts, P, L, decays, window_terms).reshape(len(starts) * L, -1)
    y = np.asarray(y_all, np.float64)[(starts[:, None] + P + np.arange(L)).reshape(-1)]
    xtx, xty = bl.normal_equations(e_all, y_all, starts, P, L, decays, window_terms)
    np.testing.assert_allclose(xtx, x.T @ x, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(xty, x.T @ y, rtol=1e-12, atol=1e-9)


def test_fit_linear_is_the_ridge_least_squares_of_the_design_matrix():
    # float64 NumPy reference: lstsq of the standardised design matrix stacked on sqrt(ridge * rows)
    # rows (the constant unpenalised), over every window, against the chunked normal equations
    rng = np.random.default_rng(4)
    spans, P, L, ridge = (1, 4, 16), 2, 6, 1e-3
    train = _linear_system_split(rng, (120, 90), spans, rng.normal(size=(30, 4)), rng.normal(size=4))
    y_all = train.y_all + rng.normal(scale=0.1, size=train.y_all.shape)        # not an exact fit
    train = Split(u_all=train.u_all, y_all=y_all, starts=train.starts, profile_ids=train.profile_ids,
                  profile_slices=train.profile_slices)
    x, y = bl._split_features(train, train.starts, P, L, spans, bl.DECAYS, True)
    x, y = x.reshape(-1, x.shape[-1]), y.reshape(-1, y.shape[-1])
    scale = np.sqrt(np.mean(x ** 2, axis=0))
    pen = np.sqrt(ridge * len(x)) * np.eye(x.shape[1])[:-1]
    ref = np.linalg.lstsq(np.vstack([x / scale, pen]), np.vstack([y, np.zeros((len(pen), 4))]),
                          rcond=None)[0] / scale[:, None]
    for chunk in (1, 7, 256):
        m = bl.fit_linear(train, P, L, spans=spans, ridge=ridge, max_windows=10 ** 6, chunk=chunk)
        np.testing.assert_allclose(m.coef, ref, rtol=1e-6, atol=1e-8)


def test_square_root_weights_are_one_over_persistence_rmse_by_hand():
    # the same rising targets: RMSE_j = a_j * sqrt(14 / 3), and w_j = (1 / RMSE_j) / mean_i (1 / RMSE_i)
    a = np.array([0.01, 0.02, 0.05, 0.1])
    split = _split(np.arange(8, dtype=np.float64)[:, None] * a[None, :])
    inv = 1.0 / (a * np.sqrt(14 / 3))
    w = bl.config_loss_weights("persistence_sqrt", split, 2, 3)
    np.testing.assert_allclose(w, inv / inv.mean(), rtol=1e-6)
    np.testing.assert_allclose(bl.config_loss_weights("persistence", split, 2, 3), bl.loss_weights(split, 2, 3))
    assert bl.config_loss_weights("equal", split, 2, 3) is None
    assert set(bl.WEIGHT_POWERS) == set(LOSS_WEIGHTS)        # every choice of the field has its weights
