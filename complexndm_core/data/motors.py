"""A family of simulated motors, one per motor seed, to tune a recipe on and to check it on.

:func:`draw_motor` turns a motor seed into a :class:`BenchParams`: motor seed 0 is the bench itself
(``BenchParams()``, bit for bit), every other seed a motor drawn from the distribution below, each
line tagged as in ``docs/pmsm_bench.md`` ("The family of motors"). ``LU(a, b)`` is log-uniform
between ``a`` and ``b``, ``U`` uniform, ``N`` normal; a factor multiplies the bench's value.

* (E13) heat capacities: ``c_pm, c_tooth, c_winding`` x ``LU(0.7, 1.4)``, ``c_yoke`` x ``LU(0.6, 3)``;
* (E14) conductances: every link and convective term x ``LU(0.7, 1.4)``, ``g_yoke_coolant`` x
  ``LU(0.6, 1.5)`` (with E13 the yoke's time constant spans a factor of about 4 to 10 over the family);
* (E15) coolant: chances of a constant, stepped and slowly varying profile ``Dirichlet(1, 1, 1)``,
  swing ``U(2, 5)`` K, drift ``U(0.2, 1)`` K, set points from ``U(15, 30)`` to that plus ``U(25, 45)``
  degC, controller lag ``U(3, 15)`` min; profile 65's coolant is drawn like the others;
* (E16) ambient: base from ``U(15, 25)`` to that plus ``U(3, 8)`` degC, drift ``U(0.5, 2.5)`` K;
* (E17) sensor offsets: each temperature ``N(0, 0.5)`` K, each current ``N(0, 1)`` A;
* (E18) sensor noise: temperatures x ``LU(0.5, 3)``, currents, voltages, speed and torque x ``LU(0.5, 3)``;
* (E19) drive cycles: the styles' chances ``Dirichlet(1, 1, 1, 1)``, the hold range x ``LU(0.5, 2)``;
* (E20) losses: copper ``r20`` x ``LU(0.8, 1.25)``, iron (yoke and tooth each) x ``LU(0.6, 1.6)``,
  rotor eddy x ``LU(0.6, 1.6)``, friction and windage x ``LU(0.6, 1.6)``.

The family is split once, before any tuning: :data:`TUNING_MOTORS` are the motors a recipe may be
tuned on (with the bench, motor 0, and ``OTHER_MOTOR``); :data:`CHECK_MOTORS` are only ever scored
at the recipe as it is (:func:`tuning_motor` refuses them).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from complexndm_core.data.bench_params import YOKE, BenchParams
from complexndm_core.data.thermal import boundary_conductances, capacitances, scaled_network

MOTOR_STREAM = 0x6D6F746F72            # "motor": the first word of every motor's seed sequence
TUNING_MOTORS = tuple(range(1, 9))     # motor seeds a recipe may be tuned on (with the bench, motor 0)
CHECK_MOTORS = tuple(range(9, 17))     # motor seeds only scored at the recipe as it is, never tuned on
# A second motor for checking a rule off the bench it was fitted on (bench seed 1; a tuning motor):
# other capacities, conductances, losses and more sensor noise.
OTHER_MOTOR = dict(c_pm=9_000.0, c_yoke=24_000.0, c_tooth=6_000.0, c_winding=3_500.0, g_yoke_coolant=30.0,
                   g_tooth_winding=30.0, g_tooth_pm_0=3.0, k_rotor_harm=9.0, r20=0.016, noise_temp=0.3)

_LINKS = ("g_yoke_ambient", "g_yoke_tooth", "g_yoke_winding", "g_tooth_winding", "g_winding_coolant",
          "g_tooth_pm_0", "g_tooth_pm_1", "g_winding_pm_0", "g_winding_pm_1", "g_pm_ambient_0", "g_pm_ambient_1")
_NOISE = ("noise_current_abs", "noise_voltage_abs", "noise_speed_abs", "noise_torque_abs")


def draw_motor(motor_seed: int) -> BenchParams:
    """The motor of ``motor_seed`` (an integer >= 0): ``BenchParams()`` for 0, else a draw from the
    family's distribution (module docstring) with ``np.random.default_rng([MOTOR_STREAM, motor_seed])``."""
    if not isinstance(motor_seed, (int, np.integer)) or isinstance(motor_seed, bool) or motor_seed < 0:
        raise ValueError(f"a motor seed is an integer >= 0 (got {motor_seed!r})")
    base = BenchParams()
    if motor_seed == 0:
        return base
    rng = np.random.default_rng([MOTOR_STREAM, int(motor_seed)])

    def lu(lo: float, hi: float) -> float:
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    def scaled(name: str, lo: float, hi: float) -> float:
        return getattr(base, name) * lu(lo, hi)

    v = {name: scaled(name, 0.7, 1.4) for name in ("c_pm", "c_tooth", "c_winding")}          # (E13)
    v["c_yoke"] = scaled("c_yoke", 0.5, 3.5)
    v |= {name: scaled(name, 0.7, 1.4) for name in _LINKS}                                  # (E14)
    v["g_yoke_coolant"] = scaled("g_yoke_coolant", 0.6, 1.6)
    low = rng.uniform(15.0, 30.0)                                                           # (E15)
    v |= dict(coolant_kinds=tuple(float(x) for x in rng.dirichlet(np.ones(3))),
              coolant_swing_K=rng.uniform(2.0, 5.0), coolant_drift_K=rng.uniform(0.2, 1.0),
              coolant_range=(low, low + rng.uniform(25.0, 45.0)), coolant_tau_s=60.0 * rng.uniform(3.0, 15.0),
              script_coolant=False)
    low = rng.uniform(15.0, 25.0)                                                           # (E16)
    v |= dict(ambient_range=(low, low + rng.uniform(3.0, 8.0)), ambient_drift_K=rng.uniform(0.5, 2.5))
    v |= dict(temp_offsets=tuple(float(x) for x in rng.normal(0.0, 0.5, 6)),               # (E17)
              current_offsets=tuple(float(x) for x in rng.normal(0.0, 1.0, 2)))
    v["noise_temp"] = scaled("noise_temp", 0.5, 3.0)                                        # (E18)
    factor = lu(0.5, 3.0)
    v |= {name: getattr(base, name) * factor for name in _NOISE}
    hold = lu(0.5, 2.0)                                                                     # (E19)
    v |= dict(style_weights=tuple(float(x) for x in rng.dirichlet(np.ones(4))),
              hold_min_s=base.hold_min_s * hold, hold_max_s=base.hold_max_s * hold)
    v["r20"] = scaled("r20", 0.8, 1.25)                                                     # (E20)
    for node in ("yoke", "tooth"):
        f = lu(0.6, 1.6)
        v |= {f"k_hyst_{node}": getattr(base, f"k_hyst_{node}") * f, f"k_eddy_{node}": getattr(base, f"k_eddy_{node}") * f}
    f = lu(0.6, 1.6)
    v |= dict(k_rotor_slot=base.k_rotor_slot * f, k_rotor_harm=base.k_rotor_harm * f)
    f = lu(0.6, 1.6)
    v |= dict(k_friction=base.k_friction * f, k_windage=base.k_windage * f)
    return dataclasses.replace(base, **{k: (float(x) if isinstance(x, np.floating) else x) for k, x in v.items()})


def tuning_motor(motor_seed: int) -> BenchParams:
    """:func:`draw_motor` for a tuning loop: a check motor (:data:`CHECK_MOTORS`) raises ``ValueError``,
    so that no choice of a recipe ever sees one."""
    if motor_seed in CHECK_MOTORS:
        raise ValueError(f"motor {motor_seed} is a check motor: it is only scored at the recipe as it is, "
                         f"never tuned on (tuning motors: 0 and {TUNING_MOTORS[0]}-{TUNING_MOTORS[-1]})")
    return draw_motor(motor_seed)


def yoke_time_constant(params: BenchParams, speed_rpm: float = 0.0) -> float:
    """The yoke's time constant (s): the time its temperature takes to cover ``1 - 1/e`` of its
    response to a step of the coolant temperature, no losses, at ``speed_rpm``. With the network's
    modes, ``T_yoke(t) = sum_k a_k (1 - exp(-lam_k t))``; the time is found by bisection."""
    lam, vec = np.linalg.eigh(scaled_network(speed_rpm, 0.0, params))        # C^-1/2 G C^-1/2
    s = 1.0 / np.sqrt(capacitances(params))
    g_c, _ = boundary_conductances(speed_rpm, params)
    a = (s[YOKE] * vec[YOKE]) * (vec.T @ (s * g_c)) / lam                    # (4,) mode weights
    lo, hi = 0.0, 100.0 / float(lam.min())
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if np.sum(a * -np.expm1(-lam * mid)) < (1.0 - np.exp(-1.0)) * a.sum() else (lo, mid)
    return 0.5 * (lo + hi)


def motor_card(motor_seed: int) -> dict:
    """What a motor is, in a few numbers (JSON-ready): its yoke's time constant and the network's
    time constants at 0 rpm (min), its capacities, the yoke's coolant link, its coolant and style
    chances, its temperature noise and offsets, and its loss factors against the bench."""
    p, b = draw_motor(motor_seed), BenchParams()
    tau = 1.0 / np.linalg.eigvalsh(scaled_network(0.0, 0.0, p))[::-1]
    return {"motor_seed": int(motor_seed), "yoke_tau_min": round(yoke_time_constant(p) / 60.0, 2),
            "time_constants_min": [round(float(t) / 60.0, 2) for t in tau],
            "c_J_per_K": [round(x) for x in (p.c_pm, p.c_yoke, p.c_tooth, p.c_winding)],
            "g_yoke_coolant": round(p.g_yoke_coolant, 1),
            "coolant_kinds": [round(x, 2) for x in p.coolant_kinds], "coolant_swing_K": round(p.coolant_swing_K, 1),
            "coolant_range": [round(x, 1) for x in p.coolant_range],
            "style_weights": [round(x, 2) for x in p.style_weights], "noise_temp_K": round(p.noise_temp, 3),
            "temp_offsets_K": [round(x, 2) for x in p.temp_offsets],
            "loss_factors": {"copper": round(p.r20 / b.r20, 2), "iron_yoke": round(p.k_hyst_yoke / b.k_hyst_yoke, 2),
                             "iron_tooth": round(p.k_hyst_tooth / b.k_hyst_tooth, 2),
                             "rotor": round(p.k_rotor_slot / b.k_rotor_slot, 2),
                             "mechanical": round(p.k_friction / b.k_friction, 2)}}
