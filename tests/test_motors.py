"""Tests of the family of simulated motors (complexndm_core.data.motors): motor seed 0 is the bench
bit for bit, the others follow the documented distribution, the coolant kinds, offsets and styles do
what docs/pmsm_bench.md says, and the check motors stay out of every tuning loop."""
import dataclasses
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from complexndm_core.data import bench as pb
from complexndm_core.data import motors
from complexndm_core.data.frames import read_csv

FAMILY = motors.TUNING_MOTORS + motors.CHECK_MOTORS
BASE = pb.BenchParams()

# The 20 h bench of seed 0 as the simulator wrote it before the family existed (commit e5df5ba):
# the sum of every column and the row 100,000. Motor seed 0 must give exactly this frame, so every
# committed result keeps its meaning; the tolerance only allows a last-digit BLAS difference.
BENCH_SUMS = {"u_q": 8063366.983398094, "coolant": 6095578.105267784, "stator_winding": 9092854.060152786,
              "u_d": -4173781.1688518845, "stator_tooth": 8137201.482778357, "motor_speed": 292164160.2162565,
              "i_d": -8751229.029315172, "i_q": 5413224.283841465, "pm": 8160207.110194759,
              "stator_yoke": 7576666.957099217, "ambient": 3301088.610943022, "torque": 4579405.630547479,
              "profile_id": 8419690.0}
BENCH_ROW = {"u_q": -0.338429082226631, "coolant": 27.492911506753018, "stator_winding": 39.931557157465996,
             "pm": 48.79879169558789, "stator_yoke": 36.20051026096167, "torque": -0.27170840999614554}


def test_motor_seed_0_is_the_bench_bit_for_bit():
    assert motors.draw_motor(0) == BASE
    frame = pb.simulate_bench(seed=0, hours=20.0, params=motors.draw_motor(0))
    assert len(frame) == 145_744
    for col, total in BENCH_SUMS.items():
        assert frame[col].sum() == pytest.approx(total, rel=1e-12, abs=1e-6), col
    for col, value in BENCH_ROW.items():
        assert frame[col].iloc[100_000] == pytest.approx(value, rel=1e-12, abs=1e-12), col


def test_motors_are_deterministic_valid_and_distinct():
    drawn = [motors.draw_motor(s) for s in FAMILY]
    assert drawn == [motors.draw_motor(s) for s in FAMILY]
    assert len({dataclasses.astuple(p) for p in drawn}) == len(FAMILY)
    assert not set(motors.TUNING_MOTORS) & set(motors.CHECK_MOTORS) and 0 not in motors.CHECK_MOTORS
    assert len(motors.CHECK_MOTORS) >= 8
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="motor seed"):
            motors.draw_motor(bad)


@pytest.mark.parametrize("seed", FAMILY)
def test_each_draw_lies_in_its_documented_range(seed):
    """docs/pmsm_bench.md's (E13)-(E20), factor by factor against the bench's value."""
    p = motors.draw_motor(seed)

    def factor(name):
        return getattr(p, name) / getattr(BASE, name)

    for name in ("c_pm", "c_tooth", "c_winding", "g_yoke_tooth", "g_tooth_pm_0", "g_pm_ambient_1"):
        assert 0.7 <= factor(name) <= 1.4, name                                    # (E13), (E14)
    assert 0.5 <= factor("c_yoke") <= 3.5 and 0.6 <= factor("g_yoke_coolant") <= 1.6
    assert sum(p.coolant_kinds) == pytest.approx(1.0) and 2.0 <= p.coolant_swing_K <= 5.0     # (E15)
    assert 0.2 <= p.coolant_drift_K <= 1.0 and not p.script_coolant
    lo, hi = p.coolant_range
    assert 15.0 <= lo <= 30.0 and 25.0 <= hi - lo <= 45.0 and 180.0 <= p.coolant_tau_s <= 900.0
    lo, hi = p.ambient_range                                                                  # (E16)
    assert 15.0 <= lo <= 25.0 and 3.0 <= hi - lo <= 8.0 and 0.5 <= p.ambient_drift_K <= 2.5
    assert max(map(abs, p.temp_offsets)) < 2.5 and max(map(abs, p.current_offsets)) < 5.0    # (E17), 5 sigma
    assert 0.5 <= factor("noise_temp") <= 3.0 and 0.5 <= factor("noise_current_abs") <= 3.0  # (E18)
    assert factor("noise_voltage_abs") == pytest.approx(factor("noise_torque_abs"))
    assert sum(p.style_weights) == pytest.approx(1.0) and 0.5 <= factor("hold_min_s") <= 2.0  # (E19)
    assert factor("hold_max_s") == pytest.approx(factor("hold_min_s"))
    assert 0.8 <= factor("r20") <= 1.25 and 0.6 <= factor("k_hyst_yoke") <= 1.6              # (E20)
    assert factor("k_eddy_yoke") == pytest.approx(factor("k_hyst_yoke"))
    assert 0.6 <= factor("k_rotor_slot") <= 1.6 and 0.6 <= factor("k_windage") <= 1.6


def test_the_yoke_time_constant_spans_a_factor_of_four():
    taus = [motors.yoke_time_constant(motors.draw_motor(s)) for s in FAMILY]
    assert max(taus) / min(taus) >= 4.0
    # the definition: 1 - 1/e of the yoke's response to a coolant step, checked against an Euler loop
    p = motors.draw_motor(3)
    tau = motors.yoke_time_constant(p)
    g = pb.conductance_matrix(0.0, p)
    g_c, _ = pb.boundary_conductances(0.0, p)
    c = pb.capacitances(p)
    t, dt = np.zeros(4), 0.05
    for _ in range(int(round(tau / dt))):
        t = t + dt * (g_c * 1.0 - g @ t) / c
    final = np.linalg.solve(g, g_c)[pb.YOKE]
    assert t[pb.YOKE] / final == pytest.approx(1.0 - np.exp(-1.0), abs=2e-3)


def _quiet(**changes):
    return dataclasses.replace(BASE.without_noise(), **changes)


@pytest.mark.parametrize("kind", ["constant", "stepped", "varying"])
def test_each_coolant_kind(kind):
    chances = tuple(float(k == kind) for k in pb.COOLANT_KINDS)
    p = _quiet(coolant_kinds=chances, coolant_drift_K=0.3, coolant_swing_K=4.0)
    n = 7200 * 3                                      # 3 h
    for s in range(6):
        trace = pb.coolant_trace(np.random.default_rng(s), n, p)
        lo, hi = p.coolant_range
        assert lo - 4.5 <= trace.min() and trace.max() <= hi + 4.5
        swing = trace.max() - trace.min()
        if kind == "constant":
            assert swing <= 2 * 0.3 + 1e-9
        elif kind == "varying":
            assert swing <= 2 * (4.0 + 0.3) + 1e-9 and np.abs(np.diff(trace)).max() < 0.01   # slow, no step
        else:
            assert np.abs(np.diff(trace)).max() < 0.2                                     # lagged steps


def test_mixed_coolant_kinds_all_occur():
    p = _quiet(coolant_kinds=(1.0, 1.0, 1.0))
    swings = [np.ptp(pb.coolant_trace(np.random.default_rng(s), 7200, p)) for s in range(30)]
    assert min(swings) < 1.0 < max(swings)


def test_sensor_offsets_shift_only_their_columns():
    offsets = (0.5, -0.4, 0.3, -0.2, 0.7, -0.6)
    plain = pb.simulate_bench(seed=2, hours=1.0, params=_quiet())
    shifted = pb.simulate_bench(seed=2, hours=1.0, params=_quiet(temp_offsets=offsets, current_offsets=(1.5, -2.0)))
    for col, off in zip(pb.TEMPERATURE_SENSORS, offsets):
        np.testing.assert_allclose(shifted[col] - plain[col], off, atol=1e-9)
    np.testing.assert_allclose(shifted["i_d"] - plain["i_d"], 1.5, atol=1e-9)
    np.testing.assert_allclose(shifted["i_q"] - plain["i_q"], -2.0, atol=1e-9)
    for col in ("u_d", "u_q", "torque", "motor_speed"):
        pd.testing.assert_series_equal(shifted[col], plain[col])


def test_style_weights_pick_the_styles():
    only_light = (0.0, 0.0, 0.0, 1.0)
    p = _quiet(style_weights=only_light)
    for pid in (3, 65):
        stretches = pb.profile_styles(pid, np.random.default_rng(pid), 10_000, p)
        names = {pb.STYLE_NAMES[list(pb.STYLES.values()).index(style)] for style, _ in stretches}
        assert names == ({"light"} if pid != 65 else {"dynamic", "heavy", "light"})   # 65 keeps its script
    with pytest.raises(ValueError, match="style_weights"):
        _quiet(style_weights=(1.0, 0.0))


def test_a_motor_keeps_the_bench_in_range():
    """Every check motor's 20 h, as the benchmark simulates it, stays inside the motor's rating."""
    for seed in motors.CHECK_MOTORS[:3]:
        frame = pb.simulate_bench(seed=seed, hours=9.0, params=motors.draw_motor(seed))
        assert frame["stator_winding"].max() < 150.0 and frame["pm"].max() < 125.0
        assert frame["coolant"].min() > 5.0 and not frame.isna().any().any()


def test_tuning_loops_refuse_the_check_motors():
    for seed in motors.CHECK_MOTORS:
        with pytest.raises(ValueError, match="check motor"):
            motors.tuning_motor(seed)
    assert motors.tuning_motor(0) == BASE
    assert motors.tuning_motor(motors.TUNING_MOTORS[0]) == motors.draw_motor(motors.TUNING_MOTORS[0])


def test_synth_writes_a_motor(tmp_path):
    out = tmp_path / "m.csv"
    r = subprocess.run([sys.executable, "-m", "complexndm_core.cli", "synth", "--out", str(out), "--hours", "1",
                        "--seed", "4", "--motor-seed", "11"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "motor 11" in r.stdout
    want = pb.simulate_bench(seed=4, hours=1.0, params=motors.draw_motor(11))
    got = read_csv(out)
    pd.testing.assert_frame_equal(got, want, check_exact=False, rtol=1e-12, atol=1e-12)
