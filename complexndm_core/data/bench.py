"""Physical PMSM thermal test-bench simulator: the built-in stand-in for the Kaggle data set.

The real data (Kirchgässner et al., "electric-motor-temperature", ``measures_v2.csv``) cannot be
downloaded here, so :func:`simulate_bench` writes a ``pandas.DataFrame`` with exactly the Kaggle
columns (:data:`COLUMNS`), sampled at 2 Hz, from a physical model of a 52 kW automotive traction
PMSM on a test bench, or of another motor of the family (``data.motors.draw_motor``). Every
equation and parameter value is listed in ``docs/pmsm_bench.md``; the numbers (E1)...(E20) refer
to it.

Pipeline, all vectorised over the samples of every profile except the thermal recurrence:

1. drive cycle (``cycles``): operating points (speed, torque) held for random durations and ramped
   between, idle phases; torque clipped to the speed-dependent envelope (current, voltage, 52 kW
   power); the coolant (bench-controlled set points, constant or slowly varying) and the ambient.
2. current control (``machine``): MTPA below the voltage limit, field weakening above it (E1)-(E4).
3. losses (``machine``): copper with ``R(T_w)``, Steinmetz iron losses in yoke and tooth, rotor
   eddy-current and mechanical losses in the rotor/magnet node (E5)-(E8).
4. thermal network (``thermal``): 4-node LPTN (Wallscheid & Böcker 2016) with speed-dependent
   convective paths (E9)-(E11), discretised exactly per step (zero-order hold, E12). The copper
   loss is affine in the winding temperature, so it is folded into the system matrix and the step
   stays exact.
5. terminal quantities (here): ``u_d, u_q`` from the dq voltage equations with ``R(T_w)``; torque
   from the currents; Gaussian sensor noise and the sensors' offsets (E17) on every recorded column.

This module is the simulator's front door: it also gives the public names of ``bench_params``,
``machine``, ``thermal`` and ``cycles`` (:data:`__all__`). Node order everywhere:
``NODES = (pm, stator_yoke, stator_tooth, stator_winding)``.
"""
from __future__ import annotations

import hashlib
import math
import time
from pathlib import Path

import numpy as np
import pandas as pd

from complexndm_core.data.bench_params import (
    COOLANT_KINDS,
    NODES,
    PM,
    RPM_TO_RAD_S,
    SAMPLE_PERIOD_S,
    STYLE_NAMES,
    TEMPERATURE_SENSORS,
    TOOTH,
    WINDING,
    YOKE,
    BenchParams,
)
from complexndm_core.data.cycles import (
    STYLES,
    CycleStyle,
    ambient_trace,
    coolant_response,
    coolant_trace,
    drive_cycle,
    initial_state,
    profile_styles,
)
from complexndm_core.data.machine import (
    copper_loss,
    copper_loss_coefficients,
    dq_voltages,
    electrical_speed,
    envelope_table,
    iron_losses,
    mtpa_d_current,
    node_losses,
    operating_point,
    rotor_losses,
    stator_flux,
    torque_envelope,
    torque_from_currents,
    winding_resistance,
)
from complexndm_core.data.thermal import (
    boundary_conductances,
    capacitances,
    conductance_matrix,
    discretise,
    operating_steady_state,
    scaled_network,
    simulate_thermal,
    steady_state,
    thermal_rhs,
    time_constants,
)

__all__ = [
    "COLUMNS", "COOLANT_KINDS", "DEFAULT_BENCH_HOURS", "HELD_OUT_HOURS", "NODES", "PM", "REAL_SPREAD",
    "RPM_TO_RAD_S", "SAMPLE_PERIOD_S", "STYLES", "STYLE_NAMES", "TEMPERATURE_SENSORS", "TOOTH", "WINDING",
    "YOKE", "BenchParams", "CycleStyle", "ambient_trace", "boundary_conductances", "capacitances",
    "conductance_matrix", "coolant_response", "coolant_trace", "copper_loss", "copper_loss_coefficients",
    "discretise", "dq_voltages", "drive_cycle", "electrical_speed", "envelope_table", "initial_state",
    "iron_losses", "mtpa_d_current", "node_losses", "operating_point", "operating_steady_state",
    "profile_styles", "rotor_losses", "scaled_network", "simulate_bench", "simulate_thermal", "simulator_digest",
    "stator_flux", "steady_state", "thermal_rhs", "time_constants", "torque_envelope",
    "torque_from_currents", "winding_resistance",
]

COLUMNS = ("u_q", "coolant", "stator_winding", "u_d", "stator_tooth", "motor_speed",
           "i_d", "i_q", "pm", "stator_yoke", "ambient", "torque", "profile_id")
HELD_OUT_HOURS = {58: 2.0, 65: 4.0, 72: 2.5}          # validation 58, test 65 and 72: fixed lengths, h
DEFAULT_BENCH_HOURS = 20.0                            # hours simulated unless asked otherwise
REAL_SPREAD = 20.0      # longest / shortest session with a fixed profile count (the real set: ~20 min to ~6 h)
SIMULATOR_FILES = ("bench_params.py", "machine.py", "thermal.py", "cycles.py", "bench.py", "motors.py")


def simulator_digest() -> str:
    """A digest (hex) of the simulator's source, every module of it (:data:`SIMULATOR_FILES`): a
    changed simulator is other data (``experiment.data_fingerprint``)."""
    h = hashlib.sha256()
    for name in SIMULATOR_FILES:
        h.update((Path(__file__).parent / name).read_bytes())
    return h.hexdigest()


def _profile_plan(rng: np.random.Generator, hours: float, profiles: int | None = None) -> list[tuple[int, float]]:
    """Profile ids with lengths in hours: the held-out 58, 65, 72 plus random sessions of 0.5-3 h
    with non-contiguous ids from 2..81 (more ids beyond 81 if needed), sorted by id.

    ``profiles`` (at least 4) fixes the number of profiles instead, as the real set's 69 over 185 h:
    the sessions' lengths are then log-uniform over a range of :data:`REAL_SPREAD` to 1 (as the real
    set's, about 20 minutes to 6 hours), scaled so that all profiles together last ``hours``."""
    remaining = hours - sum(HELD_OUT_HOURS.values())
    if profiles is not None:
        n = int(profiles) - len(HELD_OUT_HOURS)
        if n < 1 or remaining <= 0:
            raise ValueError(f"profiles must be >= {len(HELD_OUT_HOURS) + 1} and hours > "
                             f"{sum(HELD_OUT_HOURS.values()):g} (got {profiles} profiles, {hours:g} h)")
        draws = np.exp(rng.uniform(0.0, math.log(REAL_SPREAD), n))
        lengths = (draws * remaining / draws.sum()).tolist()
    else:
        lengths = []
    while profiles is None and remaining > 0:
        lengths.append(float(rng.uniform(0.5, 3.0)))
        remaining -= lengths[-1]
    pool = [i for i in range(2, max(82, len(lengths) + len(HELD_OUT_HOURS) + 2))
            if i not in HELD_OUT_HOURS]
    ids = rng.choice(np.array(pool), size=len(lengths), replace=False)
    plan = dict(zip(ids.tolist(), lengths)) | HELD_OUT_HOURS
    return sorted(plan.items())


def simulate_bench(seed: int = 0, hours: float = DEFAULT_BENCH_HOURS, params: BenchParams | None = None,
                   profiles: int | None = None) -> pd.DataFrame:
    """Simulated bench measurements with the Kaggle columns :data:`COLUMNS`, one row per 0.5 s.

    Deterministic in ``seed``: the profile plan comes from ``np.random.default_rng(seed)``, each
    profile from ``np.random.default_rng([seed, profile_id])``, so a profile does not change with
    ``hours``. Total length ``>= max(hours, 8.5 h)`` (the held-out profiles 58, 65 and 72 always
    come with 2.0, 4.0 and 2.5 h). Rows are grouped by profile, profiles sorted by id. ``profiles``
    fixes their number, with the real set's spread of lengths (``_profile_plan``).
    """
    params = BenchParams() if params is None else params
    plan = _profile_plan(np.random.default_rng(seed), hours, profiles)
    table = envelope_table(params)
    frames = [_simulate_profile(pid, int(round(h * 3600.0 / SAMPLE_PERIOD_S)), seed, params, table)
              for pid, h in plan]
    return pd.concat(frames, ignore_index=True)


def _simulate_profile(pid: int, n_samples: int, seed: int, params: BenchParams, table) -> pd.DataFrame:
    """One drive session as a frame with :data:`COLUMNS`."""
    rng = np.random.default_rng([seed, pid])
    if pid == 65 and params.script_coolant:   # scripted: warm, hot, then falling over the cool-down
        hour = int(3600.0 / SAMPLE_PERIOD_S)
        coolant = coolant_response([0, hour // 2, int(1.8 * hour), int(2.8 * hour)],
                                   [30.0, 55.0, 40.0, 25.0], n_samples, params)
    else:
        coolant = coolant_trace(rng, n_samples, params)
    ambient = ambient_trace(rng, n_samples, params)
    speed, torque_cmd = drive_cycle(rng, profile_styles(pid, rng, n_samples, params), coolant, ambient,
                                    params, table=table)
    i_d, i_q = operating_point(torque_cmd, speed, params)
    temps = simulate_thermal(initial_state(rng, coolant[0], ambient[0], params, table), i_d, i_q, speed,
                             coolant, ambient, params)
    u_d, u_q = dq_voltages(i_d, i_q, speed, temps[:, WINDING], params)
    torque = torque_from_currents(i_d, i_q, params)

    def noisy(x, abs_sigma, rel_sigma=0.0, offset=0.0):
        """(E17) The sensor's reading: Gaussian noise of ``abs + rel |x|``, then its offset."""
        read = x + rng.standard_normal(x.shape) * (abs_sigma + rel_sigma * np.abs(x))
        return read + offset if offset else read

    p, off = params, dict(zip(TEMPERATURE_SENSORS, params.temp_offsets))
    columns = {
        "u_q": noisy(u_q, p.noise_voltage_abs, p.noise_voltage_rel),
        "coolant": noisy(coolant, p.noise_temp, offset=off["coolant"]),
        "stator_winding": noisy(temps[:, WINDING], p.noise_temp, offset=off["stator_winding"]),
        "u_d": noisy(u_d, p.noise_voltage_abs, p.noise_voltage_rel),
        "stator_tooth": noisy(temps[:, TOOTH], p.noise_temp, offset=off["stator_tooth"]),
        "motor_speed": noisy(speed, p.noise_speed_abs, p.noise_speed_rel),
        "i_d": noisy(i_d, p.noise_current_abs, p.noise_current_rel, p.current_offsets[0]),
        "i_q": noisy(i_q, p.noise_current_abs, p.noise_current_rel, p.current_offsets[1]),
        "pm": noisy(temps[:, PM], p.noise_temp, offset=off["pm"]),
        "stator_yoke": noisy(temps[:, YOKE], p.noise_temp, offset=off["stator_yoke"]),
        "ambient": noisy(ambient, p.noise_temp, offset=off["ambient"]),
        "torque": noisy(torque, p.noise_torque_abs, p.noise_torque_rel),
        "profile_id": np.full(n_samples, pid, dtype=np.int64),
    }
    return pd.DataFrame(columns, columns=list(COLUMNS))


if __name__ == "__main__":
    start = time.perf_counter()
    frame = simulate_bench(seed=0)
    elapsed = time.perf_counter() - start
    print(f"simulate_bench(hours={DEFAULT_BENCH_HOURS:g}): {len(frame)} rows, {frame.profile_id.nunique()} profiles, "
          f"{elapsed:.2f} s")
    for rpm in (0.0, 3000.0, 6000.0):
        print(f"time constants at {rpm:4.0f} rpm, min:", np.round(time_constants(rpm, BenchParams()) / 60, 2))
    print(frame.describe().T[["min", "mean", "max"]].round(1))
