import jax
import jax.numpy as jnp
import numpy as np
import pytest

from complexndm_core import Config
from complexndm_core.model.network import apply_model, init_params
from complexndm_core.readouts.diagnostics import (
    eigen_movement,
    estimate_profile,
    mode_contributions,
    mode_shares,
    profile_window_starts,
    snapshot_eigenvalues,
)

CFG = Config(n_state=8, prediction_length=4, estimation_length=16, hidden_size=8)


def profile(T, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(T, 10)).astype(np.float32) * 0.3,
            (0.5 + 0.1 * rng.normal(size=(T, 4))).astype(np.float32))


def test_window_starts_tile_and_cover_the_profile():
    starts, tail = profile_window_starts(100, 4, 16)
    assert list(starts) == [0, 16, 32, 48, 64, 80] and tail is None
    starts, tail = profile_window_starts(4 + 16 * 3, 4, 16)
    assert list(starts) == [0, 16, 32] and tail is None
    starts, tail = profile_window_starts(4 + 16 * 3 + 5, 4, 16)
    assert list(starts) == [0, 16, 32, 37] and tail == 52
    with pytest.raises(ValueError, match="fewer than one window"):
        profile_window_starts(10, 4, 16)


def test_profile_estimate_equals_the_windows_and_covers_every_step():
    u, y = profile(4 + 16 * 3 + 5)
    p = init_params(jax.random.key(0), CFG)
    est = estimate_profile(p, CFG, u, y)
    assert np.all(np.isnan(est.y_hat[:4])) and not np.any(np.isnan(est.y_hat[4:]))
    # second tiled window, computed directly
    s = 16
    y_hat, states = apply_model(p, jnp.asarray(y[s:s + 4].reshape(1, -1)), jnp.asarray(u[s + 4:s + 20][None]), CFG)
    np.testing.assert_allclose(est.y_hat[s + 4:s + 20], np.asarray(y_hat[0]), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(est.states[s + 4:s + 20], np.asarray(states[0, 1:]), rtol=1e-5, atol=1e-6)
    # the tail window only fills the remainder
    s = 37
    y_hat, _ = apply_model(p, jnp.asarray(y[s:s + 4].reshape(1, -1)), jnp.asarray(u[s + 4:s + 20][None]), CFG)
    np.testing.assert_allclose(est.y_hat[52:], np.asarray(y_hat[0, 52 - (s + 4):]), rtol=1e-5, atol=1e-6)
    assert est.tail_start == 52


def test_mode_contributions_sum_to_the_output():
    u, y = profile(84)
    p = init_params(jax.random.key(1), CFG)
    est = estimate_profile(p, CFG, u, y)
    contrib = mode_contributions(p, est.states[4:])
    np.testing.assert_allclose(contrib.sum(axis=1), est.y_hat[4:], rtol=1e-4, atol=1e-5)
    shares = mode_shares(p, est.states)
    assert shares.shape == (8, 4)
    np.testing.assert_allclose(shares.sum(axis=0), 1.0)
    assert np.all(shares >= 0)


def test_eigen_movement_and_snapshots():
    a = init_params(jax.random.key(0), CFG)
    b = {**a, "v_log": a["v_log"] + 0.5}
    mv = eigen_movement(a, b)
    lam_a = np.exp(-np.exp(np.float64(a["v_log"])) + 1j * np.exp(np.float64(a["theta_log"])))
    lam_b = np.exp(-np.exp(np.float64(b["v_log"])) + 1j * np.exp(np.float64(a["theta_log"])))
    np.testing.assert_allclose(mv[:4], np.abs(lam_b - lam_a), rtol=1e-5)
    np.testing.assert_allclose(mv[4:], mv[:4], rtol=1e-6)
    steps, lam = snapshot_eigenvalues([{"step": 0, "v_log": a["v_log"].tolist(), "theta_log": a["theta_log"].tolist()},
                                       {"step": 9, "v_log": b["v_log"].tolist(), "theta_log": b["theta_log"].tolist()}])
    assert list(steps) == [0, 9] and lam.shape == (2, 8)


def test_mode_shares_weigh_each_coefficient_by_its_states_rms_size():
    """``|C[n, k]| * rms_t |x_n(t)|`` computed here with plain loops in float64, states of very
    different sizes (so weights of one would give 1/N each), a NaN row that must be ignored."""
    rng = np.random.default_rng(4)
    n, T, k = 6, 40, 4
    params = {"C": {"w_re": rng.normal(size=(n, k)).astype(np.float32),
                    "w_im": rng.normal(size=(n, k)).astype(np.float32)}}
    size = np.array([0.01, 0.1, 1.0, 3.0, 10.0, 0.5])
    states = (rng.normal(size=(T, n)) + 1j * rng.normal(size=(T, n))) * size
    states[7] = np.nan
    want = np.zeros((n, k))
    for j in range(n):
        finite = [states[t, j] for t in range(T) if t != 7]
        rms = np.sqrt(sum(abs(x) ** 2 for x in finite) / len(finite))
        for i in range(k):
            want[j, i] = abs(complex(float(params["C"]["w_re"][j, i]), float(params["C"]["w_im"][j, i]))) * rms
    want /= want.sum(axis=0, keepdims=True)
    np.testing.assert_allclose(mode_shares(params, states), want, rtol=1e-6)
    assert want[4].min() > 2 / n                     # the large state's share is far from the uniform 1/N
