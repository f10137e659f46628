"""The parameters of one simulated motor on its bench (:class:`BenchParams`) and the names the
simulator's modules share. ``BenchParams()`` is the bench: a 52 kW automotive traction IPMSM; a
motor of the family (``data.motors.draw_motor``) is another ``BenchParams``. ``docs/pmsm_bench.md``
lists every value; the tags (E1)...(E20) refer to it.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

NODES = ("pm", "stator_yoke", "stator_tooth", "stator_winding")
PM, YOKE, TOOTH, WINDING = range(4)
SAMPLE_PERIOD_S = 0.5                                 # 2 Hz, as the Kaggle file
RPM_TO_RAD_S = 2.0 * math.pi / 60.0
STYLE_NAMES = ("steady", "dynamic", "heavy", "light")       # the drive-cycle styles (cycles.STYLES), in order
COOLANT_KINDS = ("constant", "stepped", "varying")           # how a profile's coolant moves (cycles.coolant_trace)
TEMPERATURE_SENSORS = NODES + ("coolant", "ambient")         # the order of BenchParams.temp_offsets


@dataclass(frozen=True)
class BenchParams:
    """Every parameter of the bench simulator. Defaults: a 52 kW automotive traction IPMSM."""
    # --- thermal capacitances (E9) ---
    c_pm: float = 13_000.0            # rotor node (magnets, rotor lamination, shaft), J/K
    c_yoke: float = 18_000.0          # stator yoke incl. the adjacent housing, J/K
    c_tooth: float = 4_500.0          # stator teeth, J/K
    c_winding: float = 5_000.0        # copper winding incl. end windings and insulation, J/K
    # --- thermal conductances, speed independent (E10) ---
    g_yoke_coolant: float = 42.0      # yoke -> water jacket, W/K
    g_yoke_ambient: float = 1.5       # yoke/housing surface -> ambient air, W/K
    g_yoke_tooth: float = 70.0        # yoke <-> tooth (lamination), W/K
    g_yoke_winding: float = 8.0       # winding <-> yoke via the slot bottom, W/K
    g_tooth_winding: float = 24.0     # winding <-> tooth via the slot liner, W/K
    g_winding_coolant: float = 2.0    # end winding -> water-cooled end shields (potting), W/K
    # --- convective conductances G = g0 + g1 * |n| / 1000 rpm (E11) ---
    g_tooth_pm_0: float = 2.2         # air gap tooth <-> rotor at standstill, W/K
    g_tooth_pm_1: float = 0.7         # air gap, increase per 1000 rpm, W/K
    g_winding_pm_0: float = 0.5       # end-space air end winding <-> rotor at standstill, W/K
    g_winding_pm_1: float = 0.2       # end-space air, increase per 1000 rpm, W/K
    g_pm_ambient_0: float = 0.9       # rotor -> ambient via shaft and end-space air at standstill, W/K
    g_pm_ambient_1: float = 0.1       # rotor -> ambient, increase per 1000 rpm, W/K
    # --- electrical machine (E1)-(E4) ---
    pole_pairs: int = 4               # pole pairs p, 1
    psi_pm: float = 0.1               # permanent-magnet flux linkage, Vs
    l_d: float = 0.33e-3              # d-axis inductance, H
    l_q: float = 0.78e-3              # q-axis inductance (interior PMSM: L_q > L_d), H
    r20: float = 0.012                # phase resistance at 20 degC, Ohm
    alpha_cu: float = 0.00393         # temperature coefficient of copper resistance, 1/K
    u_max: float = 138.0              # inverter voltage limit, peak phase voltage (~U_dc/sqrt(3), U_dc = 240 V), V
    voltage_margin: float = 0.95      # share of u_max the controller plans with (R drop, dynamics), 1
    i_max: float = 300.0              # inverter current limit, peak phase current, A
    t_max: float = 256.0              # largest motoring torque command, Nm
    t_min: float = -240.0             # largest braking torque command (negative), Nm
    p_max: float = 52_000.0           # mechanical power limit |T| * omega, W
    n_max: float = 6_000.0            # largest speed set point, rpm
    # --- losses (E5)-(E8) ---
    k_hyst_yoke: float = 0.70         # yoke hysteresis loss at nominal flux psi_pm, W/Hz
    k_eddy_yoke: float = 3.0e-3       # yoke eddy-current loss at nominal flux, W/Hz^2
    k_hyst_tooth: float = 0.60        # tooth hysteresis loss at nominal flux, W/Hz
    k_eddy_tooth: float = 2.6e-3      # tooth eddy-current loss at nominal flux, W/Hz^2
    k_rotor_slot: float = 4.0         # rotor/magnet eddy loss from slot harmonics, W/krpm^2
    k_rotor_harm: float = 6.0         # rotor/magnet eddy loss from current harmonics at i_max, W/krpm^2
    k_friction: float = 3.0           # bearing friction, into the rotor node, W/krpm
    k_windage: float = 0.15           # windage, into the rotor node, W/krpm^3
    # --- sensor noise (Gaussian, sigma = abs + rel * |x|) ---
    noise_temp: float = 0.1           # every temperature, K
    noise_current_abs: float = 0.3    # i_d, i_q, A
    noise_current_rel: float = 0.01   # i_d, i_q, 1
    noise_voltage_abs: float = 0.2    # u_d, u_q, V
    noise_voltage_rel: float = 0.01   # u_d, u_q, 1
    noise_speed_abs: float = 1.0      # motor_speed, rpm
    noise_speed_rel: float = 1e-3     # motor_speed, 1
    noise_torque_abs: float = 0.3     # torque, Nm
    noise_torque_rel: float = 3e-3    # torque, 1
    # --- bench: drive cycles and boundary temperatures ---
    hold_min_s: float = 20.0          # shortest hold of an operating point, s
    hold_max_s: float = 1200.0        # longest hold of an operating point, s
    rating_winding: float = 140.0     # steady-state winding temperature a sustained point may reach, degC
    rating_pm: float = 115.0          # steady-state magnet temperature a sustained point may reach, degC
    overload_hold_max_s: float = 90.0 # longest hold of an overload point, s
    speed_ramp: tuple[float, float] = (150.0, 800.0)   # range of speed ramp rates, rpm/s
    torque_ramp: tuple[float, float] = (40.0, 400.0)   # range of torque ramp rates, Nm/s
    coolant_range: tuple[float, float] = (18.0, 70.0)  # coolant set points, degC
    coolant_hold_min: tuple[float, float] = (15.0, 90.0)  # duration of one coolant set point, min
    coolant_tau_s: float = 420.0      # time constant of the coolant controller, s
    ambient_range: tuple[float, float] = (20.0, 27.0)  # base ambient temperature of a profile, degC
    # --- the family's knobs (E13)-(E20); these defaults are the bench, and then no draw is made ---
    coolant_kinds: tuple[float, float, float] = (0.0, 1.0, 0.0)  # chance of a constant, stepped, varying coolant per profile (E15)
    coolant_drift_K: float = 0.4      # peak of the slow drift on every coolant trace, K (E15)
    coolant_swing_K: float = 5.0      # peak of a varying profile's slow coolant swing, K (E15)
    script_coolant: bool = True       # profile 65 keeps its scripted coolant steps (else drawn like any profile) (E15)
    ambient_drift_K: float = 1.2      # peak of the ambient's slow drift, K (E16)
    temp_offsets: tuple[float, ...] = (0.0,) * 6       # sensor offsets of pm, yoke, tooth, winding, coolant, ambient, K (E17)
    current_offsets: tuple[float, float] = (0.0, 0.0)  # sensor offsets of i_d, i_q, A (E17)
    style_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)  # relative chance of each drive style per stretch (E19)

    def __post_init__(self):
        if not self.l_q > self.l_d > 0:
            raise ValueError(f"need L_q > L_d > 0 (an interior PMSM), got l_d={self.l_d}, l_q={self.l_q}")
        if self.psi_pm / self.l_d < self.i_max:
            raise ValueError("field weakening needs psi_pm / l_d >= i_max "
                             f"(got {self.psi_pm / self.l_d:.0f} A < {self.i_max} A)")
        for name, n in (("coolant_kinds", len(COOLANT_KINDS)), ("style_weights", len(STYLE_NAMES)),
                        ("temp_offsets", len(TEMPERATURE_SENSORS)), ("current_offsets", 2)):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} needs {n} values, got {len(getattr(self, name))}")
        for name in ("coolant_kinds", "style_weights"):
            w = getattr(self, name)
            if min(w) < 0 or sum(w) <= 0:
                raise ValueError(f"{name} must be chances >= 0 with a positive sum, got {w}")

    def without_noise(self) -> BenchParams:
        """The same bench with every sensor-noise level set to zero."""
        return dataclasses.replace(self, **{f.name: 0.0 for f in dataclasses.fields(self)
                                            if f.name.startswith("noise_")})

