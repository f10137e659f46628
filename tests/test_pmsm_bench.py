"""Tests of the PMSM bench simulator: frame format, physics of the network, losses and drive."""
import dataclasses

import numpy as np
import pandas as pd
import pytest

from complexndm_core.data import bench as pb

P = pb.BenchParams()
TEMPS = ["pm", "stator_yoke", "stator_tooth", "stator_winding"]
ROWS_PER_HOUR = int(3600 / pb.SAMPLE_PERIOD_S)


@pytest.fixture(scope="module")
def bench20():
    """The default 20 h data, seed 0."""
    return pb.simulate_bench(seed=0, hours=20.0)


@pytest.fixture(scope="module")
def clean():
    """A noise-free bench (minimum length), where identities between columns hold exactly."""
    return pb.simulate_bench(seed=3, hours=1.0, params=P.without_noise())


def constant_inputs(n, torque=120.0, speed=3000.0, coolant=40.0, ambient=25.0, params=P):
    """Arrays ``(n,)`` of one held operating point and its dq currents."""
    i_d, i_q = pb.operating_point(np.full(n, torque), np.full(n, speed), params)
    return i_d, i_q, np.full(n, speed), np.full(n, coolant), np.full(n, ambient)


# ---------------------------------------------------------------------------- frame format

def test_columns_dtypes_and_profiles(bench20):
    assert tuple(bench20.columns) == pb.COLUMNS == (
        "u_q", "coolant", "stator_winding", "u_d", "stator_tooth", "motor_speed",
        "i_d", "i_q", "pm", "stator_yoke", "ambient", "torque", "profile_id")
    assert all(pd.api.types.is_numeric_dtype(bench20[c]) for c in pb.COLUMNS)
    assert pd.api.types.is_integer_dtype(bench20["profile_id"])
    assert not bench20.isna().any().any()
    assert len(bench20) >= 20 * ROWS_PER_HOUR                   # >= 20 h at one row per 0.5 s
    ids = bench20["profile_id"].to_numpy()
    starts = np.flatnonzero(np.diff(ids)) + 1
    assert len(np.unique(ids)) == len(starts) + 1               # each profile one contiguous block
    counts = bench20.groupby("profile_id").size()
    assert {58, 65, 72} <= set(counts.index)
    for pid, hours in pb.HELD_OUT_HOURS.items():
        assert counts[pid] == round(hours * ROWS_PER_HOUR) and hours >= 1.5
    others = counts.drop(list(pb.HELD_OUT_HOURS)) / ROWS_PER_HOUR
    assert len(others) >= 3 and others.between(0.5, 3.0).all() and others.nunique() == len(others)


def test_deterministic_in_seed():
    a = pb.simulate_bench(seed=7, hours=9.0)
    pd.testing.assert_frame_equal(a, pb.simulate_bench(seed=7, hours=9.0))
    b = pb.simulate_bench(seed=8, hours=9.0)
    assert not np.allclose(a[TEMPS].to_numpy()[:1000], b[TEMPS].to_numpy()[:1000])


def test_profile_independent_of_hours(bench20):
    short = pb.simulate_bench(seed=0, hours=1.0)
    assert set(short["profile_id"]) == set(pb.HELD_OUT_HOURS)    # minimum: the held-out profiles
    pd.testing.assert_frame_equal(short[short.profile_id == 65].reset_index(drop=True),
                                  bench20[bench20.profile_id == 65].reset_index(drop=True))


# ---------------------------------------------------------------------------- thermal network

@pytest.mark.parametrize("speed", [0.0, 2500.0, 6000.0])
def test_conductance_matrix_is_a_network(speed):
    g = pb.conductance_matrix(speed, P)
    g_c, g_a = pb.boundary_conductances(speed, P)
    np.testing.assert_allclose(g, g.T)
    assert np.all(np.linalg.eigvalsh(g) > 0)
    assert np.all(g - np.diag(np.diag(g)) <= 0)
    np.testing.assert_allclose(g.sum(axis=1), g_c + g_a)        # internal links conserve heat


def test_air_gap_conductance_grows_with_speed():
    g0, g6 = pb.conductance_matrix(0.0, P), pb.conductance_matrix(6000.0, P)
    assert -g6[pb.TOOTH, pb.PM] > -g0[pb.TOOTH, pb.PM] > 0
    assert -g6[pb.WINDING, pb.PM] > -g0[pb.WINDING, pb.PM] > 0
    np.testing.assert_allclose(g6[pb.YOKE, pb.TOOTH], g0[pb.YOKE, pb.TOOTH])


@pytest.mark.parametrize("speed", [0.0, 3000.0, 6000.0])
def test_time_constants(speed):
    lam = np.linalg.eigvals(-pb.conductance_matrix(speed, P) / pb.capacitances(P)[:, None])
    assert np.all(lam.real < 0) and np.allclose(lam.imag, 0.0)
    tau_min = -1.0 / lam.real / 60.0
    assert 20.0 <= tau_min.max() <= 120.0
    assert tau_min.min() < 10.0
    np.testing.assert_allclose(np.sort(tau_min), pb.time_constants(speed, P) / 60.0, rtol=1e-9)


def test_rotor_cools_faster_at_speed():
    assert pb.time_constants(6000.0, P)[-1] < pb.time_constants(0.0, P)[-1]


def test_steady_state_solves_the_network():
    loss = np.array([50.0, 300.0, 250.0, 900.0])
    t_ss = pb.steady_state(loss, 40.0, 25.0, 3000.0, P)
    np.testing.assert_allclose(pb.thermal_rhs(t_ss, loss, 40.0, 25.0, 3000.0, P), 0.0, atol=1e-12)
    assert np.all(t_ss > 40.0) and t_ss[pb.WINDING] == t_ss.max()
    batch = pb.steady_state(np.stack([loss, 2 * loss]), np.array([40.0, 40.0]), 25.0,
                            np.array([3000.0, 3000.0]), P)
    np.testing.assert_allclose(batch[0], t_ss)
    np.testing.assert_allclose(batch[1], pb.steady_state(2 * loss, 40.0, 25.0, 3000.0, P))
    # linear in the losses: twice the loss, twice the rise above the no-load state
    no_load = pb.steady_state(np.zeros(4), 40.0, 25.0, 3000.0, P)
    np.testing.assert_allclose(batch[1] - no_load, 2 * (t_ss - no_load))


def test_integration_reaches_steady_state_constant_losses():
    params = dataclasses.replace(P, alpha_cu=0.0)              # losses independent of temperature
    n = 12 * ROWS_PER_HOUR                                      # > 10 slowest time constants
    i_d, i_q, speed, coolant, ambient = constant_inputs(n, params=params)
    temps = pb.simulate_thermal(np.full(4, 30.0), i_d, i_q, speed, coolant, ambient, params)
    loss = pb.node_losses(i_d[0], i_q[0], speed[0], 0.0, params)
    t_ss = pb.steady_state(loss, coolant[0], ambient[0], speed[0], params)
    assert np.abs(temps[-1] - t_ss).max() < 0.05
    assert np.abs(temps[0] - t_ss).max() > 20.0                # it had somewhere to go


def test_integration_reaches_steady_state_with_hot_copper():
    n = 12 * ROWS_PER_HOUR
    i_d, i_q, speed, coolant, ambient = constant_inputs(n, torque=150.0, speed=1500.0)
    temps = pb.simulate_thermal(np.full(4, 40.0), i_d, i_q, speed, coolant, ambient, P)
    t_end = temps[-1]
    loss_at_end = pb.node_losses(i_d[0], i_q[0], speed[0], t_end[pb.WINDING], P)
    np.testing.assert_allclose(t_end, pb.steady_state(loss_at_end, 40.0, 25.0, 1500.0, P), atol=0.05)
    np.testing.assert_allclose(t_end, pb.operating_steady_state(i_d[0], i_q[0], 1500.0, 40.0, 25.0, P),
                               atol=0.05)
    cold_copper = pb.steady_state(pb.node_losses(i_d[0], i_q[0], 1500.0, 20.0, P), 40.0, 25.0, 1500.0, P)
    assert t_end[pb.WINDING] > cold_copper[pb.WINDING] + 1.0    # R(T) matters


def test_exact_step_matches_rk4_of_the_ode():
    rng = np.random.default_rng(1)
    n, sub = 240, 10
    speed, torque = pb.drive_cycle(rng, [(pb.STYLES["dynamic"], n)], np.full(n, 45.0),
                                   np.full(n, 24.0), P)
    i_d, i_q = pb.operating_point(torque, speed, P)
    coolant = 45.0 + np.linspace(0.0, 3.0, n)
    ambient = np.full(n, 24.0)
    t0 = np.array([50.0, 45.0, 48.0, 60.0])
    exact = pb.simulate_thermal(t0, i_d, i_q, speed, coolant, ambient, P)

    def rhs(t, k):
        loss = pb.node_losses(i_d[k], i_q[k], speed[k], t[pb.WINDING], P)
        return pb.thermal_rhs(t, loss, coolant[k], ambient[k], speed[k], P)

    h, t, ref = pb.SAMPLE_PERIOD_S / sub, t0.copy(), [t0]
    for k in range(n - 1):
        for _ in range(sub):
            k1 = rhs(t, k)
            k2 = rhs(t + 0.5 * h * k1, k)
            k3 = rhs(t + 0.5 * h * k2, k)
            k4 = rhs(t + h * k3, k)
            t = t + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        ref.append(t)
    np.testing.assert_allclose(exact, np.array(ref), atol=1e-8)
    assert np.ptp(exact[:, pb.WINDING]) > 1.0


def test_zero_loss_equilibrium():
    n = 20 * ROWS_PER_HOUR
    zeros = np.zeros(n)
    t0 = 33.0
    stay = pb.simulate_thermal(np.full(4, t0), zeros, zeros, zeros, zeros + t0, zeros + t0, P)
    np.testing.assert_allclose(stay, t0, atol=1e-9)
    np.testing.assert_allclose(pb.node_losses(0.0, 0.0, 0.0, 80.0, P), 0.0)
    back = pb.simulate_thermal(np.array([90.0, 60.0, 70.0, 110.0]), zeros, zeros, zeros,
                               zeros + t0, zeros + t0, P)
    np.testing.assert_allclose(back[-1], t0, atol=1e-3)
    assert np.all(np.diff(np.abs(back - t0).max(axis=1)) <= 1e-9)  # no node overshoots


# ---------------------------------------------------------------------------- losses

def test_copper_loss():
    i_d, i_q = -100.0, 200.0
    p20 = 1.5 * P.r20 * (i_d ** 2 + i_q ** 2)
    np.testing.assert_allclose(pb.copper_loss(i_d, i_q, 20.0, P), p20)
    np.testing.assert_allclose(pb.copper_loss(i_d, i_q, 120.0, P), p20 * (1 + 0.00393 * 100.0))
    assert P.alpha_cu == 0.00393


def test_iron_losses_follow_steinmetz():
    zero = pb.iron_losses(0.0, 0.0, 0.0, P)
    np.testing.assert_allclose(zero, 0.0)
    f1, f2 = 1000.0, 2000.0                                     # same flux (no current), double f
    y1, t1 = pb.iron_losses(0.0, 0.0, f1, P)
    y2, _ = pb.iron_losses(0.0, 0.0, f2, P)
    f_hz = P.pole_pairs * f1 / 60.0
    np.testing.assert_allclose(y1, P.k_hyst_yoke * f_hz + P.k_eddy_yoke * f_hz ** 2)
    assert 2.0 * y1 < y2 < 4.0 * y1                             # between hysteresis and eddy scaling
    y_fw, t_fw = pb.iron_losses(-150.0, 0.0, f1, P)             # field weakening lowers the flux
    np.testing.assert_allclose(y_fw / y1, ((P.psi_pm - P.l_d * 150.0) / P.psi_pm) ** 2)
    assert t_fw < t1


def test_rotor_losses_grow_with_speed_and_current():
    low, high = pb.rotor_losses(0.0, 0.0, 2000.0, P), pb.rotor_losses(0.0, 0.0, 6000.0, P)
    assert pb.rotor_losses(0.0, 0.0, 0.0, P) == 0.0 and 3.0 * low < high < 27.0 * low
    eddy_only = dataclasses.replace(P, k_friction=0.0, k_windage=0.0)
    np.testing.assert_allclose(pb.rotor_losses(0.0, 0.0, 6000.0, eddy_only),
                               9.0 * pb.rotor_losses(0.0, 0.0, 2000.0, eddy_only))
    assert pb.rotor_losses(-100.0, 200.0, 6000.0, P) > high


# ---------------------------------------------------------------------------- drive

def test_mtpa_is_the_least_current_for_the_torque():
    for i_s in (50.0, 150.0, 300.0):
        beta = np.linspace(0.0, np.pi / 2, 20001)
        torque = pb.torque_from_currents(-i_s * np.sin(beta), i_s * np.cos(beta), P)
        i_d = pb.mtpa_d_current(i_s, P)
        best = pb.torque_from_currents(i_d, np.sqrt(i_s ** 2 - i_d ** 2), P)
        assert best >= torque.max() - 1e-6 and i_d < 0


def test_operating_point_meets_torque_and_limits():
    speed = np.repeat(np.linspace(0.0, 6000.0, 61), 21)
    share = np.tile(np.linspace(-1.0, 1.0, 21), 61)
    torque = 0.98 * share * pb.torque_envelope(speed, P)
    torque = np.clip(torque, P.t_min, P.t_max)
    i_d, i_q = pb.operating_point(torque, speed, P)
    np.testing.assert_allclose(pb.torque_from_currents(i_d, i_q, P), torque, atol=0.05)
    assert np.all(np.hypot(i_d, i_q) <= P.i_max * (1 + 1e-9)) and np.all(i_d <= 0)
    flux_volt = pb.electrical_speed(speed, P) * pb.stator_flux(i_d, i_q, P)
    assert np.all(flux_volt <= P.voltage_margin * P.u_max * (1 + 1e-6))
    assert np.any(i_d < pb.mtpa_d_current(np.hypot(i_d, i_q), P) - 1.0)   # field weakening used
    assert np.all(torque * speed * pb.RPM_TO_RAD_S <= P.p_max * (1 + 1e-9))


def test_drive_cycle_holds_and_ramps():
    rng = np.random.default_rng(5)
    n = 2 * ROWS_PER_HOUR
    speed, torque = pb.drive_cycle(rng, [(pb.STYLES["steady"], n // 2), (pb.STYLES["dynamic"], n - n // 2)],
                                   np.full(n, 60.0), np.full(n, 25.0), P)
    assert speed.shape == torque.shape == (n,)
    held = (np.diff(speed) == 0) & (np.diff(torque) == 0)
    assert held.mean() > 0.8                                    # operating points are held, not noise
    assert np.abs(np.diff(speed)).max() <= P.speed_ramp[1] * pb.SAMPLE_PERIOD_S + 1e-9
    assert np.abs(np.diff(torque)).max() <= 0.5 * P.t_max            # ramped, never stepped
    assert speed.min() >= 0 and speed.max() <= P.n_max
    assert len(np.unique(speed[1:][held])) >= 10 and np.any(torque < 0) and np.any(speed == 0)


def test_boundary_traces_are_slow_and_in_range():
    rng = np.random.default_rng(2)
    n = 3 * ROWS_PER_HOUR
    coolant, ambient = pb.coolant_trace(rng, n, P), pb.ambient_trace(rng, n, P)
    lo, hi = P.coolant_range
    assert lo - 0.5 <= coolant.min() and coolant.max() <= hi + 0.5
    assert np.abs(np.diff(coolant)).max() <= (hi - lo) / P.coolant_tau_s * pb.SAMPLE_PERIOD_S + 0.01
    assert 15.0 <= ambient.min() and ambient.max() <= 32.0


# ---------------------------------------------------------------------------- whole frames

@pytest.mark.parametrize("seed", [0, 1])
def test_ranges_over_20_hours(seed, bench20):
    df = bench20 if seed == 0 else pb.simulate_bench(seed=seed, hours=20.0)
    temps = df[TEMPS].to_numpy()
    assert 10.0 <= temps.min() and temps.max() <= 150.0
    assert df["stator_winding"].max() > 90.0                    # the motor does get hot
    assert df["motor_speed"].between(-300.0, 6100.0).all() and df["motor_speed"].max() > 5000.0
    assert df["torque"].between(-250.0, 265.0).all() and df["torque"].min() < -100.0
    assert df["i_d"].between(-1.1 * P.i_max, 10.0).all() and df["i_q"].abs().max() <= 1.1 * P.i_max
    assert df["u_d"].abs().max() <= 1.1 * P.u_max and df["u_q"].abs().max() <= 1.1 * P.u_max
    assert df["coolant"].between(15.0, 75.0).all() and df["ambient"].between(15.0, 32.0).all()
    # the winding is the hottest node whenever the motor is loaded
    loaded = (df["i_d"] ** 2 + df["i_q"] ** 2) > 150.0 ** 2
    assert (df.loc[loaded, "stator_winding"] > df.loc[loaded, "stator_yoke"]).mean() > 0.95


def test_noise_free_frame_respects_voltage_limit(clean):
    u_s = np.hypot(clean["u_d"], clean["u_q"])
    assert u_s.max() <= P.u_max and u_s.max() > 0.9 * P.u_max


def test_torque_column_matches_currents(bench20, clean):
    exact = pb.torque_from_currents(clean["i_d"], clean["i_q"], P)
    np.testing.assert_allclose(clean["torque"], exact, atol=1e-9)
    from_currents = pb.torque_from_currents(bench20["i_d"], bench20["i_q"], P)
    loaded = bench20["torque"].abs() > 30.0
    rel = ((bench20["torque"] - from_currents) / bench20["torque"])[loaded]
    assert rel.abs().median() < 0.03 and abs(rel.mean()) < 0.005  # agreement up to sensor noise


def test_power_balance(clean):
    p_el = 1.5 * (clean["u_d"] * clean["i_d"] + clean["u_q"] * clean["i_q"])
    p_cu = pb.copper_loss(clean["i_d"], clean["i_q"], clean["stator_winding"], P)
    p_mech = clean["torque"] * clean["motor_speed"] * pb.RPM_TO_RAD_S
    np.testing.assert_allclose(p_el, p_cu + p_mech, atol=1e-6 * np.abs(p_el).max())
    assert (p_mech < -5_000).any() and (p_mech > 30_000).any()  # motoring and generating


def test_noise_levels(clean):
    noisy = pb.simulate_bench(seed=3, hours=1.0)
    resid = noisy["pm"] - clean["pm"]
    assert 0.5 * P.noise_temp < resid.std() < 1.5 * P.noise_temp
    np.testing.assert_array_equal(noisy["profile_id"], clean["profile_id"])
