"""complexndm_core.readouts.analysis: time scales, ring statistics, trajectories and step sizes."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from complexndm_core.model.eigen import eigenvalues, init_eigen_params
from complexndm_core.readouts.analysis import (
    describe_eigenvalues,
    excess_travel,
    initial_states,
    kolmogorov_sf,
    ks_uniform,
    mean_step_size_by_phase,
    overshoot,
    periods,
    ring_eigenvalues,
    ring_statistics,
    spectral_radius,
    step_response,
    step_sizes,
    time_constants,
    trajectories,
)


def _polar(r, theta):
    return np.asarray(r, np.float64) * np.exp(1j * np.asarray(theta, np.float64))


# --------------------------------------------------------------------------- time scales

def test_time_constants_and_periods_match_formulas(x64):
    r = np.array([0.5, 0.9, 0.99, 1.0, 0.0])
    theta = np.array([0.1, math.pi / 4, 0.0, math.pi / 2, 0.0])   # index 3: lambda = i, |lambda| = 1 exactly
    lam = jnp.asarray(_polar(r, theta))
    dt = 4.0
    tau = np.asarray(time_constants(lam, dt))
    np.testing.assert_allclose(tau[:3], -dt / np.log(r[:3]), rtol=1e-12)
    assert tau[3] == np.inf and tau[4] == 0.0
    per = np.asarray(periods(lam, dt))
    np.testing.assert_allclose(per[[0, 1, 3]], 2 * math.pi * dt / theta[[0, 1, 3]], rtol=1e-12)
    assert per[2] == np.inf and per[4] == np.inf


def test_conjugates_share_time_scales():
    v_log, theta_log = init_eigen_params(jax.random.PRNGKey(0), 8, 0.4, 0.8, math.pi / 4)
    lam = eigenvalues(v_log, theta_log)
    tau, per = np.asarray(time_constants(lam, 4.0)), np.asarray(periods(lam, 4.0))
    np.testing.assert_allclose(tau[:8], tau[8:], rtol=1e-6)
    np.testing.assert_allclose(per[:8], per[8:], rtol=1e-6)
    assert np.all(tau > 0) and np.all(np.isfinite(per))


def test_bad_dt_raises():
    with pytest.raises(ValueError, match="dt_s"):
        time_constants(jnp.ones((2,), jnp.complex64), 0.0)
    with pytest.raises(ValueError, match="dt_s"):
        periods(jnp.ones((2,), jnp.complex64), -1.0)


def test_describe_and_spectral_radius(x64):
    lam = jnp.asarray(_polar([0.5, 0.8], [math.pi / 2, -math.pi / 4]))
    d = describe_eigenvalues(lam, 2.0)
    np.testing.assert_allclose(d["magnitude"], [0.5, 0.8])
    np.testing.assert_allclose(d["phase_deg"], [90.0, -45.0])
    np.testing.assert_allclose(d["phase_pi"], [0.5, -0.25])
    np.testing.assert_allclose(d["re"], [0.0, 0.8 / math.sqrt(2)], atol=1e-15)
    np.testing.assert_allclose(d["period_s"], [8.0, 16.0])
    np.testing.assert_allclose(d["tau_s"], -2.0 / np.log([0.5, 0.8]))
    assert spectral_radius(lam) == pytest.approx(0.8)


# --------------------------------------------------------------------------- KS

@pytest.mark.parametrize("x, q", [(1.2238, 0.10), (1.3581, 0.05), (1.6276, 0.01), (1.9495, 0.001)])
def test_kolmogorov_sf_critical_values(x, q):
    assert kolmogorov_sf(x) == pytest.approx(q, rel=2e-3)


def test_kolmogorov_sf_limits_and_continuity():
    assert kolmogorov_sf(0.0) == 1.0 and kolmogorov_sf(-1.0) == 1.0
    assert kolmogorov_sf(0.2) == pytest.approx(1.0, abs=1e-12)
    assert kolmogorov_sf(1.0) == pytest.approx(0.26999967, abs=1e-7)
    assert kolmogorov_sf(1.18 - 1e-9) == pytest.approx(kolmogorov_sf(1.18 + 1e-9), abs=1e-8)
    xs = np.linspace(0.05, 3.0, 200)
    qs = np.array([kolmogorov_sf(x) for x in xs])
    assert np.all(np.diff(qs) <= 1e-12)


def test_kolmogorov_sf_matches_scipy():
    special = pytest.importorskip("scipy.special")
    for x in (0.3, 0.6, 0.9, 1.1, 1.3, 2.0):
        assert kolmogorov_sf(x) == pytest.approx(float(special.kolmogorov(x)), abs=1e-10)


@pytest.mark.parametrize("n", [1, 10, 1000])
def test_ks_of_a_perfect_grid(n):
    # Midpoints (i - 1/2)/n are the best n-point fit of U(0, 1): D = 1/(2n) exactly.
    d, _ = ks_uniform((np.arange(n) + 0.5) / n, 0.0, 1.0)
    assert d == pytest.approx(0.5 / n, rel=1e-12)
    # Right endpoints i/n: D = 1/n, and scaling the support changes nothing.
    d, _ = ks_uniform(3.0 + 2.0 * np.arange(1, n + 1) / n, 3.0, 5.0)
    assert d == pytest.approx(1.0 / n, rel=1e-12)


def test_ks_of_a_point_mass():
    d, p = ks_uniform(np.zeros(100), 0.0, 1.0)
    assert d == pytest.approx(1.0) and p < 1e-30


def test_ks_bad_support():
    with pytest.raises(ValueError, match="high"):
        ks_uniform([0.5], 1.0, 1.0)


def test_ring_samples_pass_and_a_wrong_ring_fails():
    r_min, r_max, phi = 0.4, 0.8, math.pi / 4
    p_r2, p_phase = [], []
    for seed in range(20):
        lam = ring_eigenvalues(jax.random.PRNGKey(seed), 512, r_min, r_max, phi)
        s = ring_statistics(lam, r_min, r_max, phi)
        p_r2.append(s.p_r2)
        p_phase.append(s.p_phase)
        assert s.spectral_radius <= r_max + 1e-6
        assert np.all(s.phase > 0) and np.all(s.phase <= phi * (1 + 1e-6))
    # Under the null the p-values are uniform: none tiny, mean near 1/2.
    assert min(p_r2) > 1e-3 and min(p_phase) > 1e-3
    assert 0.3 < np.mean(p_r2) < 0.7 and 0.3 < np.mean(p_phase) < 0.7

    lam = ring_eigenvalues(jax.random.PRNGKey(0), 512, r_min, r_max, phi)
    wrong = ring_statistics(lam, 0.5, 0.9, math.pi / 2)
    assert wrong.p_r2 < 1e-6 and wrong.p_phase < 1e-6
    # |lambda| itself (not squared) uniform would be the wrong density for the area-uniform ring.
    big = ring_eigenvalues(jax.random.PRNGKey(0), 4096, r_min, r_max, phi)
    _, p_linear = ks_uniform(np.sqrt(ring_statistics(big, r_min, r_max, phi).r2), r_min, r_max)
    assert p_linear < 1e-6


# --------------------------------------------------------------------------- trajectories

def _ring64(n=6, phi=math.pi / 3, seed=1):
    lam = ring_eigenvalues(jax.random.PRNGKey(seed), n, 0.8, 0.99, phi, dtype=jnp.float64)
    x0 = initial_states(jax.random.PRNGKey(seed + 100), n, dtype=jnp.complex128)
    return lam, x0


@pytest.mark.parametrize("mode", ["serial", "parallel"])
def test_zero_input_trajectory_is_lambda_power(x64, mode):
    lam, x0 = _ring64()
    assert lam.dtype == jnp.complex128
    xs = np.asarray(trajectories(lam, x0, 50, mode=mode))
    t = np.arange(51)[:, None]
    expect = np.asarray(lam)[None, :] ** t * np.asarray(x0)[None, :]
    assert xs.shape == (51, 6)
    np.testing.assert_allclose(xs, expect, rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("mode", ["serial", "parallel"])
def test_step_input_trajectory_is_geometric_series(x64, mode):
    lam, x0 = _ring64()
    xs = np.asarray(trajectories(lam, x0, 40, step_input=True, mode=mode))
    la, x0n = np.asarray(lam)[None, :], np.asarray(x0)[None, :]
    t = np.arange(41)[:, None]
    expect = la ** t * x0n + (1 - la ** t) / (1 - la)
    np.testing.assert_allclose(xs, expect, rtol=1e-10, atol=1e-12)


def test_float32_trajectory_close_to_float64_reference():
    lam = ring_eigenvalues(jax.random.PRNGKey(3), 4, 0.9, 1.0, 0.1 * math.pi)
    x0 = initial_states(jax.random.PRNGKey(4), 4)
    xs = np.asarray(trajectories(lam, x0, 30))
    assert xs.dtype == np.complex64
    expect = np.asarray(lam, np.complex128)[None, :] ** np.arange(31)[:, None] * np.asarray(x0, np.complex128)[None, :]
    np.testing.assert_allclose(xs, expect, atol=1e-5)


def test_step_sizes_zero_input_analytic(x64):
    lam, x0 = _ring64()
    steps = np.asarray(step_sizes(trajectories(lam, x0, 30)))
    t = np.arange(1, 31)[:, None]
    la = np.asarray(lam)[None, :]
    expect = np.abs(la) ** (t - 1) * np.abs(la - 1) * np.abs(np.asarray(x0))[None, :]
    assert steps.shape == (30, 6)
    np.testing.assert_allclose(steps, expect, rtol=1e-10)


def test_mean_step_size_by_phase(x64):
    key = jax.random.PRNGKey(7)
    n, r_min, r_max, steps = 5, 0.9, 0.999, 25
    x0 = initial_states(jax.random.PRNGKey(8), n, dtype=jnp.complex128)
    phases = [0.02 * math.pi, 0.1 * math.pi, 0.5 * math.pi, math.pi]
    got = np.asarray(mean_step_size_by_phase(key, phases, n, r_min, r_max, x0, steps, dtype=jnp.float64))
    t = np.arange(1, steps + 1)[:, None]
    for phi, g in zip(phases, got):
        la = np.asarray(ring_eigenvalues(key, n, r_min, r_max, phi, dtype=jnp.float64))[None, :]
        expect = np.mean(np.abs(la) ** (t - 1) * np.abs(la - 1) * np.abs(np.asarray(x0))[None, :])
        assert g == pytest.approx(expect, rel=1e-10)
    assert np.all(np.diff(got) > 0), "a larger phase bound must give larger steps"


def test_same_key_rings_differ_only_in_phase():
    key = jax.random.PRNGKey(11)
    a = np.asarray(ring_eigenvalues(key, 16, 0.9, 1.0, math.pi))
    b = np.asarray(ring_eigenvalues(key, 16, 0.9, 1.0, 0.1 * math.pi))
    np.testing.assert_allclose(np.abs(a), np.abs(b), rtol=1e-6)
    np.testing.assert_allclose(np.angle(b), 0.1 * np.angle(a) % (2 * math.pi), rtol=1e-5, atol=1e-6)


def test_step_response_overshoot_grows_with_phase(x64):
    key = jax.random.PRNGKey(2)
    small = ring_eigenvalues(key, 8, 0.9, 0.95, 0.02 * math.pi, dtype=jnp.float64)
    large = ring_eigenvalues(key, 8, 0.9, 0.95, math.pi, dtype=jnp.float64)
    ys, yl = step_response(small, 200), step_response(large, 200)
    assert ys.shape == (201, 8)
    np.testing.assert_allclose(np.asarray(ys[0]), 0.0, atol=1e-15)
    # x_t = (1 - lambda^t) / (1 - lambda) from rest
    la = np.asarray(large)[None, :]
    t = np.arange(201)[:, None]
    expect = np.real((1 - la ** t) / (1 - la)) / np.real(1 / (1 - la))
    np.testing.assert_allclose(np.asarray(yl), expect, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(ys[-1]), 1.0, atol=1e-3)
    assert float(jnp.mean(overshoot(yl))) > 10 * float(jnp.mean(overshoot(ys))) + 1e-3


def test_excess_travel_matches_reference_and_analytic(x64):
    # float64 NumPy reference on a random ring, and the closed form of a negative real mode:
    # lambda = -r gives y_t = 1 - (-r)^t, so sum_{t=1..L} |y_t - y_{t-1}| = (1 + r)(1 - r^L) / (1 - r).
    lam = ring_eigenvalues(jax.random.PRNGKey(3), 8, 0.5, 0.99, math.pi, dtype=jnp.float64)
    y = step_response(lam, 150)
    ref = np.abs(np.diff(np.asarray(y), axis=0)).sum(0) - 1.0
    np.testing.assert_allclose(np.asarray(excess_travel(y)), ref, rtol=1e-12)
    r, n = 0.9, 80
    got = float(excess_travel(step_response(jnp.asarray([-r + 0j]), n))[0])
    assert got == pytest.approx((1 + r) * (1 - r ** n) / (1 - r) - 1.0, rel=1e-10)
    # a real positive mode rises monotonically: no overshoot, no excess travel
    mono = step_response(jnp.asarray([0.8 + 0j, 0.99 + 0j]), 3000)
    np.testing.assert_allclose(np.asarray(excess_travel(mono)), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(overshoot(mono)), 0.0, atol=1e-12)


def test_overshoot_peaks_at_a_middle_phase_excess_travel_keeps_growing(x64):
    # Why the Phase page's mean overshoot is larger at pi/4 than at pi: the peak height against the
    # steady state is not monotone in the phase for |lambda| near 1, while the travel grows.
    theta = np.linspace(0.02, 1.0, 50) * math.pi
    over = np.asarray(overshoot(step_response(jnp.asarray(0.97 * np.exp(1j * theta)), 400)))
    peak = int(np.argmax(over))
    assert 0 < peak < len(theta) // 2 and over[-1] < 0.5 * over[peak]
    assert over[-1] == pytest.approx(0.97, rel=1e-3)      # theta = pi: y_1 = 1 + |lambda|
    # over a ring (the page's rings: same magnitudes and phase fractions for every bound)
    key = jax.random.PRNGKey(0)
    phis = (0.05, 0.1, 0.25, 0.5, 0.75, 1.0)
    ys = [step_response(ring_eigenvalues(key, 16, 0.9, 1.0, p * math.pi, dtype=jnp.float64), 200) for p in phis]
    mean_over = np.array([float(jnp.mean(overshoot(y))) for y in ys])
    mean_travel = np.array([float(jnp.mean(excess_travel(y))) for y in ys])
    assert np.all(np.diff(mean_travel) > 0)
    assert mean_over[-1] < mean_over[1]          # pi overshoots less than pi/10, as the page showed
