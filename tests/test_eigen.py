import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from complexndm_core import eigenvalues, init_eigen_params
from complexndm_core.model.config import Config
from complexndm_core.model.eigen import check_ring, unique_eigenvalues


def ks_uniform(x, lo, hi):
    """Kolmogorov-Smirnov statistic of samples x against U(lo, hi)."""
    x = np.sort((np.asarray(x, np.float64) - lo) / (hi - lo))
    n = len(x)
    i = np.arange(1, n + 1)
    return max(np.max(i / n - x), np.max(x - (i - 1) / n))


@pytest.mark.parametrize("r_min,r_max,phase", [(0.9, 1.0, 0.1 * math.pi), (0.4, 0.8, math.pi / 4),
                                               (0.0, 0.5, math.pi), (0.5, 1.0, 0.5 * math.pi)])
def test_ring_is_uniform(r_min, r_max, phase):
    """|lambda|^2 ~ U(r_min^2, r_max^2) and phase ~ U(0, max_phase): KS at alpha = 0.001."""
    n = 20000
    v_log, theta_log = init_eigen_params(jax.random.key(1), n, r_min, r_max, phase)
    lam = np.asarray(unique_eigenvalues(v_log, theta_log), np.complex128)
    crit = 1.95 / math.sqrt(n)  # KS critical value, alpha = 0.001
    assert ks_uniform(np.abs(lam) ** 2, r_min ** 2, r_max ** 2) < crit
    assert ks_uniform(np.angle(lam), 0.0, phase) < crit
    # and the test has power: the wrong ring is rejected
    assert ks_uniform(np.abs(lam), r_min, r_max) > crit or r_min > 0.85


def test_formula_is_the_papers():
    v_log, theta_log = init_eigen_params(jax.random.key(0), 16, 0.9, 1.0, 0.1 * math.pi)
    lam = np.asarray(eigenvalues(v_log, theta_log), np.complex128)
    want = np.exp(-np.exp(np.float64(v_log)) + 1j * np.exp(np.float64(theta_log)))
    np.testing.assert_allclose(lam[:16], want, rtol=1e-6)
    np.testing.assert_array_equal(lam[16:], np.conj(lam[:16]))
    assert np.all(np.abs(lam) <= 1.0) and np.all(np.abs(lam) >= 0.9 - 1e-6)
    assert np.all(np.angle(lam[:16]) > 0) and np.all(np.angle(lam[:16]) <= 0.1 * math.pi + 1e-6)


def test_same_key_same_ring_other_key_other_ring():
    a = init_eigen_params(jax.random.key(5), 8, 0.5, 1.0, 1.0)
    b = init_eigen_params(jax.random.key(5), 8, 0.5, 1.0, 1.0)
    c = init_eigen_params(jax.random.key(6), 8, 0.5, 1.0, 1.0)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("v", [-1e4, -100.0, -30.0, -5.0, 0.0, 5.0, 80.0, 1e4])
@pytest.mark.parametrize("t", [-1e4, -30.0, 0.0, 1.0, 50.0, 1e4])
def test_magnitude_below_one_for_any_finite_parameters(v, t):
    lam = eigenvalues(jnp.full((3,), v, jnp.float32), jnp.full((3,), t, jnp.float32))
    assert np.all(np.isfinite(np.asarray(lam)))
    assert np.all(np.abs(np.asarray(lam)) < 1.0)


def test_r_max_one_never_gives_unit_magnitude():
    v_log, theta_log = init_eigen_params(jax.random.key(2), 100000, 0.999, 1.0, 0.1)
    assert np.all(np.isfinite(np.asarray(v_log))) and np.all(np.isfinite(np.asarray(theta_log)))
    assert np.all(np.abs(np.asarray(eigenvalues(v_log, theta_log))) < 1.0)


@pytest.mark.parametrize("kw,name", [
    (dict(r_min=0.5, r_max=0.5), "r_min"), (dict(r_min=0.8, r_max=0.4), "r_min"),
    (dict(r_max=1.1), "r_max"), (dict(r_min=-0.1), "r_min"),
    (dict(max_phase=0.0), "max_phase"), (dict(max_phase=-1.0), "max_phase"),
    (dict(n_unique=0), "n_unique")])
def test_bad_settings_name_the_parameter(kw, name):
    args = dict(n_unique=4, r_min=0.9, r_max=1.0, max_phase=0.3) | kw
    with pytest.raises(ValueError, match=name):
        init_eigen_params(jax.random.key(0), **args)


def test_the_ring_and_the_config_share_one_phase_rule():
    for phi in (0.0, -0.1, 2 * math.pi + 1e-9, math.inf, math.nan):
        with pytest.raises(ValueError, match="max_phase"):
            check_ring(0.9, 1.0, phi)
        with pytest.raises(ValueError, match="max_phase"):
            Config(max_phase=phi)
    for phi in (1e-6, math.pi, 2 * math.pi):
        check_ring(0.9, 1.0, phi)
        assert Config(max_phase=phi).max_phase == phi
