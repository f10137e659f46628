"""Physical PMSM thermal test-bench simulator: the built-in stand-in for the Kaggle data set.

The real data (Kirchgässner et al., "electric-motor-temperature", ``measures_v2.csv``) cannot be
downloaded here, so :func:`simulate_bench` writes a ``pandas.DataFrame`` with exactly the Kaggle
columns (:data:`COLUMNS`), sampled at 2 Hz, from a physical model of a 52 kW automotive traction
PMSM on a test bench. Every equation and parameter value is listed in ``docs/pmsm_bench.md``; the
numbers below (E1)...(E12) refer to it.

Pipeline, all vectorised over the samples of every profile except the thermal recurrence:

1. drive cycle: operating points (speed, torque) held for random durations and ramped between,
   idle phases; torque clipped to the speed-dependent envelope (current, voltage, 52 kW power);
   slowly varying coolant (bench-controlled set points) and ambient temperature.
2. current control: MTPA below the voltage limit, field weakening above it (E1)-(E4).
3. losses: copper with ``R(T_w)``, Steinmetz iron losses in yoke and tooth, rotor eddy-current and
   mechanical losses in the rotor/magnet node (E5)-(E8).
4. thermal network: 4-node LPTN (Wallscheid & Böcker 2016) with speed-dependent convective paths
   (E9)-(E11), discretised exactly per step (zero-order hold, E12). The copper loss is affine in the
   winding temperature, so it is folded into the system matrix and the step stays exact.
5. terminal quantities: ``u_d, u_q`` from the dq voltage equations with ``R(T_w)``; torque from
   the currents; Gaussian sensor noise on every recorded column.

Node order everywhere: ``NODES = (pm, stator_yoke, stator_tooth, stator_winding)``.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pandas as pd

COLUMNS = ("u_q", "coolant", "stator_winding", "u_d", "stator_tooth", "motor_speed",
           "i_d", "i_q", "pm", "stator_yoke", "ambient", "torque", "profile_id")
NODES = ("pm", "stator_yoke", "stator_tooth", "stator_winding")
PM, YOKE, TOOTH, WINDING = range(4)
SAMPLE_PERIOD_S = 0.5                                 # 2 Hz, as the Kaggle file
HELD_OUT_HOURS = {58: 2.0, 65: 4.0, 72: 2.5}          # validation 58, test 65 and 72: fixed lengths, h
RPM_TO_RAD_S = 2.0 * math.pi / 60.0
DEFAULT_BENCH_HOURS = 20.0                            # hours simulated unless asked otherwise
REAL_SPREAD = 20.0      # longest / shortest session with a fixed profile count (the real set: ~20 min to ~6 h)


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

    def __post_init__(self):
        if not self.l_q > self.l_d > 0:
            raise ValueError(f"need L_q > L_d > 0 (an interior PMSM), got l_d={self.l_d}, l_q={self.l_q}")
        if self.psi_pm / self.l_d < self.i_max:
            raise ValueError("field weakening needs psi_pm / l_d >= i_max "
                             f"(got {self.psi_pm / self.l_d:.0f} A < {self.i_max} A)")

    def without_noise(self) -> BenchParams:
        """The same bench with every sensor-noise level set to zero."""
        return dataclasses.replace(self, **{f.name: 0.0 for f in dataclasses.fields(self)
                                            if f.name.startswith("noise_")})


# ----------------------------------------------------------------------------------------------
# electrical machine (E1)-(E4)
# ----------------------------------------------------------------------------------------------

def electrical_speed(speed_rpm, params: BenchParams):
    """Electrical angular speed ``omega = p * 2 pi n / 60``, rad/s; same shape as ``speed_rpm``."""
    return params.pole_pairs * RPM_TO_RAD_S * np.asarray(speed_rpm, dtype=float)


def torque_from_currents(i_d, i_q, params: BenchParams):
    """(E1) ``T = 3/2 p (psi_pm i_q + (L_d - L_q) i_d i_q)``, Nm; currents are dq peak values, A."""
    i_d, i_q = np.asarray(i_d, dtype=float), np.asarray(i_q, dtype=float)
    return 1.5 * params.pole_pairs * (params.psi_pm * i_q + (params.l_d - params.l_q) * i_d * i_q)


def winding_resistance(t_winding, params: BenchParams):
    """``R(T_w) = R20 (1 + alpha_cu (T_w - 20))``, Ohm; ``t_winding`` in degC."""
    return params.r20 * (1.0 + params.alpha_cu * (np.asarray(t_winding, dtype=float) - 20.0))


def dq_voltages(i_d, i_q, speed_rpm, t_winding, params: BenchParams):
    """(E2) Steady-state dq voltages, V: ``u_d = R i_d - omega L_q i_q``,
    ``u_q = R i_q + omega (L_d i_d + psi_pm)``. All arguments broadcast; returns ``(u_d, u_q)``."""
    r = winding_resistance(t_winding, params)
    omega = electrical_speed(speed_rpm, params)
    u_d = r * i_d - omega * params.l_q * i_q
    u_q = r * i_q + omega * (params.l_d * i_d + params.psi_pm)
    return u_d, u_q


def stator_flux(i_d, i_q, params: BenchParams):
    """Stator flux-linkage magnitude ``|psi_s| = sqrt((psi_pm + L_d i_d)^2 + (L_q i_q)^2)``, Vs."""
    return np.hypot(params.psi_pm + params.l_d * np.asarray(i_d), params.l_q * np.asarray(i_q))


def mtpa_d_current(i_s, params: BenchParams):
    """(E3) MTPA d-current for current magnitude ``i_s`` (A, >= 0) of an IPMSM (L_q > L_d), A (<= 0):
    ``i_d = (psi - sqrt(psi^2 + 8 dL^2 i_s^2)) / (4 dL)``, ``dL = L_q - L_d``."""
    dl = params.l_q - params.l_d
    i_s = np.asarray(i_s, dtype=float)
    return (params.psi_pm - np.sqrt(params.psi_pm ** 2 + 8.0 * dl ** 2 * i_s ** 2)) / (4.0 * dl)


def _flux_limit(speed_rpm, params: BenchParams):
    """Flux the controller may use at a speed, ``voltage_margin * u_max / omega``, Vs (inf at 0)."""
    omega = np.abs(electrical_speed(speed_rpm, params))
    with np.errstate(divide="ignore"):
        return np.where(omega > 0, params.voltage_margin * params.u_max / np.maximum(omega, 1e-12), np.inf)


def envelope_table(params: BenchParams, n_grid: int = 241, n_id: int = 1201):
    """Torque envelope tabulated on speeds ``0 .. 1.2 n_max``: ``(speed_rpm (n_grid,), torque (n_grid,))``.

    The largest torque magnitude the drive can hold, Nm: min(motoring command limit ``t_max``,
    power limit ``p_max / omega_mech``, current-and-voltage limit), the last maximised over
    ``i_d`` on a grid of ``n_id`` values in ``[-i_max, 0]`` with ``i_q`` as large as both the
    current circle and the flux limit allow. Braking torque is limited by ``|t_min|`` likewise.
    """
    grid = np.linspace(0.0, 1.2 * params.n_max, n_grid)
    i_d = np.linspace(-params.i_max, 0.0, n_id)[None, :]
    psi_lim = np.minimum(_flux_limit(grid, params), 1e6)[:, None]
    iq_volt = np.sqrt(np.maximum(psi_lim ** 2 - (params.psi_pm + params.l_d * i_d) ** 2, 0.0)) / params.l_q
    i_q = np.minimum(np.sqrt(params.i_max ** 2 - i_d ** 2), iq_volt)
    t_elec = torque_from_currents(i_d, i_q, params).max(axis=1)
    t_power = params.p_max / np.maximum(grid * RPM_TO_RAD_S, 1e-9)
    return grid, np.minimum(np.minimum(t_elec, t_power), params.t_max)


def torque_envelope(speed_rpm, params: BenchParams, table=None):
    """Largest motoring torque at ``speed_rpm`` (any shape), Nm, interpolated in
    :func:`envelope_table` (pass ``table`` to reuse one; constant beyond ``1.2 n_max``)."""
    grid, t_env = envelope_table(params) if table is None else table
    return np.interp(np.abs(np.asarray(speed_rpm, dtype=float)), grid, t_env)


def operating_point(torque_cmd, speed_rpm, params: BenchParams, iters: int = 40):
    """(E3)-(E4) dq currents realising a torque command at a speed, A; arrays of one shape.

    MTPA current (tabulated, inverted by interpolation) while the stator flux stays below the
    voltage limit; otherwise field weakening: the largest ``i_d`` on the constant-torque curve
    ``i_q = T / (3/2 p (psi_pm + (L_d - L_q) i_d))`` whose flux meets the limit (bisection;
    the flux falls monotonically with ``i_d`` on that curve since ``psi_pm / L_d >= i_max``).
    The command must lie inside :func:`torque_envelope`. Returns ``(i_d, i_q)``.
    """
    torque = np.asarray(torque_cmd, dtype=float)
    k = 1.5 * params.pole_pairs
    i_s_tab = np.linspace(0.0, 1.05 * params.i_max, 2049)
    id_tab = mtpa_d_current(i_s_tab, params)
    t_tab = torque_from_currents(id_tab, np.sqrt(i_s_tab ** 2 - id_tab ** 2), params)

    def iq_on_curve(i_d):
        return torque / (k * (params.psi_pm + (params.l_d - params.l_q) * i_d))

    i_d = np.interp(np.abs(torque), t_tab, id_tab)
    psi_lim = _flux_limit(speed_rpm, params)
    weaken = stator_flux(i_d, iq_on_curve(i_d), params) > psi_lim
    lo, hi = np.full_like(i_d, -params.i_max), i_d.copy()
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        too_much = stator_flux(mid, iq_on_curve(mid), params) > psi_lim
        hi, lo = np.where(too_much, mid, hi), np.where(too_much, lo, mid)
    i_d = np.where(weaken, lo, i_d)
    return i_d, iq_on_curve(i_d)


# ----------------------------------------------------------------------------------------------
# losses (E5)-(E8)
# ----------------------------------------------------------------------------------------------

def copper_loss_coefficients(i_d, i_q, params: BenchParams):
    """(E5) Copper loss as an affine function of the winding temperature, ``P_cu = a + b T_w``:
    ``3/2 R(T_w) (i_d^2 + i_q^2)`` with ``a = 3/2 R20 (1 - 20 alpha) i^2`` (W) and
    ``b = 3/2 R20 alpha i^2`` (W/K). Returns ``(a, b)`` shaped like the currents."""
    p20 = 1.5 * params.r20 * (np.asarray(i_d, dtype=float) ** 2 + np.asarray(i_q, dtype=float) ** 2)
    return p20 * (1.0 - 20.0 * params.alpha_cu), p20 * params.alpha_cu


def copper_loss(i_d, i_q, t_winding, params: BenchParams):
    """(E5) ``P_cu = 3/2 R(T_w) (i_d^2 + i_q^2)``, W."""
    a, b = copper_loss_coefficients(i_d, i_q, params)
    return a + b * np.asarray(t_winding, dtype=float)


def iron_losses(i_d, i_q, speed_rpm, params: BenchParams):
    """(E6) Steinmetz iron losses ``(k_h f + k_e f^2) (|psi_s| / psi_pm)^2`` in yoke and tooth, W.

    ``f = p |n| / 60`` is the electrical frequency (Hz); the flux density scales with the stator
    flux, so field weakening lowers it. Returns ``(P_yoke, P_tooth)``.
    """
    f = params.pole_pairs * np.abs(np.asarray(speed_rpm, dtype=float)) / 60.0
    b2 = (stator_flux(i_d, i_q, params) / params.psi_pm) ** 2
    return ((params.k_hyst_yoke * f + params.k_eddy_yoke * f ** 2) * b2,
            (params.k_hyst_tooth * f + params.k_eddy_tooth * f ** 2) * b2)


def rotor_losses(i_d, i_q, speed_rpm, params: BenchParams):
    """(E7)-(E8) Rotor node losses, W: magnet/rotor eddy currents from slot and current harmonics
    ``(k_slot + k_harm (i_s / i_max)^2) (n/1000)^2`` plus friction ``k_f |n|/1000`` and windage
    ``k_w (|n|/1000)^3``."""
    n = np.abs(np.asarray(speed_rpm, dtype=float)) / 1000.0
    i_s2 = (np.asarray(i_d, dtype=float) ** 2 + np.asarray(i_q, dtype=float) ** 2) / params.i_max ** 2
    return (params.k_rotor_slot + params.k_rotor_harm * i_s2) * n ** 2 + params.k_friction * n \
        + params.k_windage * n ** 3


def node_losses(i_d, i_q, speed_rpm, t_winding, params: BenchParams):
    """Losses of the four nodes ``(pm, yoke, tooth, winding)``, W; shape ``(..., 4)``."""
    p_yoke, p_tooth = iron_losses(i_d, i_q, speed_rpm, params)
    return np.stack(np.broadcast_arrays(rotor_losses(i_d, i_q, speed_rpm, params), p_yoke, p_tooth,
                                        copper_loss(i_d, i_q, t_winding, params)), axis=-1)


# ----------------------------------------------------------------------------------------------
# thermal network (E9)-(E12)
# ----------------------------------------------------------------------------------------------

def capacitances(params: BenchParams) -> np.ndarray:
    """Node heat capacities ``C``, J/K; shape ``(4,)``."""
    return np.array([params.c_pm, params.c_yoke, params.c_tooth, params.c_winding])


def boundary_conductances(speed_rpm, params: BenchParams):
    """Conductances of each node to coolant and to ambient, W/K; each shape ``(..., 4)``."""
    n = np.abs(np.asarray(speed_rpm, dtype=float)) / 1000.0
    zero = np.zeros_like(n)
    g_c = np.stack([zero, zero + params.g_yoke_coolant, zero, zero + params.g_winding_coolant], axis=-1)
    g_a = np.stack([params.g_pm_ambient_0 + params.g_pm_ambient_1 * n, zero + params.g_yoke_ambient,
                    zero, zero], axis=-1)
    return g_c, g_a


def conductance_matrix(speed_rpm, params: BenchParams) -> np.ndarray:
    """(E10)-(E11) Network matrix ``G`` with ``C dT/dt = P - G T + g_c T_c + g_a T_a``, W/K.

    ``G_ij = -g_ij`` between connected nodes, ``G_ii = sum_j g_ij + g_c,i + g_a,i``; symmetric and
    positive definite. Shape ``(..., 4, 4)`` for ``speed_rpm`` of shape ``(...)``.
    """
    n = np.abs(np.asarray(speed_rpm, dtype=float)) / 1000.0
    g = np.zeros(n.shape + (4, 4))
    links = ((YOKE, TOOTH, params.g_yoke_tooth), (YOKE, WINDING, params.g_yoke_winding),
             (TOOTH, WINDING, params.g_tooth_winding),
             (TOOTH, PM, params.g_tooth_pm_0 + params.g_tooth_pm_1 * n),
             (WINDING, PM, params.g_winding_pm_0 + params.g_winding_pm_1 * n))
    for i, j, gij in links:
        g[..., i, j] -= gij
        g[..., j, i] -= gij
        g[..., i, i] += gij
        g[..., j, j] += gij
    g_c, g_a = boundary_conductances(speed_rpm, params)
    idx = np.arange(4)
    g[..., idx, idx] += g_c + g_a
    return g


def thermal_rhs(t_nodes, p_loss, t_coolant, t_ambient, speed_rpm, params: BenchParams):
    """(E9) ``dT/dt = C^-1 (P - G T + g_c T_c + g_a T_a)``, K/s; ``t_nodes``, ``p_loss`` ``(..., 4)``."""
    g_c, g_a = boundary_conductances(speed_rpm, params)
    heat = (np.asarray(p_loss, dtype=float) + g_c * np.asarray(t_coolant)[..., None]
            + g_a * np.asarray(t_ambient)[..., None]
            - np.einsum("...ij,...j->...i", conductance_matrix(speed_rpm, params), t_nodes))
    return heat / capacitances(params)


def steady_state(p_loss, t_coolant, t_ambient, speed_rpm, params: BenchParams) -> np.ndarray:
    """Temperatures (degC) of the 4 nodes for constant node losses ``p_loss`` (W, ``(..., 4)``):
    the solution of ``G T = P + g_c T_c + g_a T_a``. Returns shape ``(..., 4)``."""
    g_c, g_a = boundary_conductances(speed_rpm, params)
    rhs = np.asarray(p_loss, dtype=float) + g_c * np.asarray(t_coolant)[..., None] \
        + g_a * np.asarray(t_ambient)[..., None]
    g = np.broadcast_to(conductance_matrix(speed_rpm, params), rhs.shape + (4,))
    return np.linalg.solve(g, rhs[..., None])[..., 0]


def operating_steady_state(i_d, i_q, speed_rpm, t_coolant, t_ambient, params: BenchParams) -> np.ndarray:
    """Steady state (degC, ``(..., 4)``) of a constant operating point, with the copper loss at the
    winding temperature it settles at: ``(G - b e_w e_w^T) T = P(T_w = 0) + g_c T_c + g_a T_a``."""
    _, p_cu_b = copper_loss_coefficients(i_d, i_q, params)
    g_c, g_a = boundary_conductances(speed_rpm, params)
    rhs = node_losses(i_d, i_q, speed_rpm, 0.0, params) + g_c * np.asarray(t_coolant)[..., None] \
        + g_a * np.asarray(t_ambient)[..., None]
    g = conductance_matrix(speed_rpm, params)
    g[..., WINDING, WINDING] -= p_cu_b
    g = np.broadcast_to(g, rhs.shape + (4,))
    return np.linalg.solve(g, rhs[..., None])[..., 0]


def time_constants(speed_rpm, params: BenchParams, cu_slope=0.0) -> np.ndarray:
    """Time constants ``-1 / eig(-C^-1 G_eff)`` of the network, s, ascending; shape ``(..., 4)``.
    ``cu_slope`` (W/K) is the copper-loss slope ``b`` of (E5), which lowers the winding diagonal."""
    return 1.0 / np.linalg.eigvalsh(_scaled_network(speed_rpm, cu_slope, params))[..., ::-1]


def _scaled_network(speed_rpm, cu_slope, params: BenchParams) -> np.ndarray:
    """``M = C^-1/2 (G - b e_w e_w^T) C^-1/2``, symmetric; eig(M) = eig(C^-1 G_eff), 1/s."""
    g = conductance_matrix(speed_rpm, params)
    g[..., WINDING, WINDING] -= np.asarray(cu_slope, dtype=float)
    s = 1.0 / np.sqrt(capacitances(params))
    return g * s[:, None] * s[None, :]


def discretise(speed_rpm, cu_slope, params: BenchParams, dt: float = SAMPLE_PERIOD_S):
    """(E12) Exact zero-order-hold step of ``C dT/dt = u - G_eff T`` over ``dt`` seconds:
    ``T_{k+1} = A T_k + B u_k``. Arrays ``(N,)`` -> ``A``, ``B`` of shape ``(N, 4, 4)`` (``B`` in K/W).

    ``G_eff = G - b e_w e_w^T`` carries the temperature-dependent part of the copper loss. With
    ``M = C^-1/2 G_eff C^-1/2 = V diag(lam) V^T``: ``A = C^-1/2 V e^{-lam dt} V^T C^1/2`` and
    ``B = C^-1/2 V diag((1 - e^{-lam dt}) / lam) V^T C^-1/2``.
    """
    lam, v = np.linalg.eigh(_scaled_network(speed_rpm, cu_slope, params))
    s = 1.0 / np.sqrt(capacitances(params))
    decay = np.exp(-lam * dt)
    a = np.einsum("nik,nk,njk->nij", v, decay, v) * s[:, None] / s[None, :]
    b = np.einsum("nik,nk,njk->nij", v, -np.expm1(-lam * dt) / lam, v) * s[:, None] * s[None, :]
    return a, b


def simulate_thermal(t0, i_d, i_q, speed_rpm, t_coolant, t_ambient, params: BenchParams,
                     dt: float = SAMPLE_PERIOD_S) -> np.ndarray:
    """Node temperatures of one profile, degC, shape ``(N, 4)``; row 0 is ``t0`` (shape ``(4,)``).

    Inputs are arrays ``(N,)`` held constant over each step of ``dt`` s (zero-order hold). The step
    is exact for the linear network with the winding-temperature-dependent copper loss (E5), so
    the only error is the hold of the inputs. Steps with the same (speed, current) share one
    eigen-decomposition.
    """
    speed = np.asarray(speed_rpm, dtype=float)
    p_cu_a, p_cu_b = copper_loss_coefficients(i_d, i_q, params)
    p_rest = node_losses(i_d, i_q, speed, 0.0, params)
    p_rest[:, WINDING] = p_cu_a
    g_c, g_a = boundary_conductances(speed, params)
    u = p_rest + g_c * np.asarray(t_coolant)[:, None] + g_a * np.asarray(t_ambient)[:, None]
    key, inverse = np.unique(np.stack([speed, p_cu_b], axis=1), axis=0, return_inverse=True)
    a_u, b_u = discretise(key[:, 0], key[:, 1], params, dt)
    inverse = inverse.reshape(-1)
    b_u_k = np.einsum("nij,nj->ni", b_u[inverse], u)
    out = np.empty((speed.shape[0], 4))
    out[0] = t = np.asarray(t0, dtype=float)
    a_list = list(a_u)                                   # list indexing is faster in the loop
    for k in range(speed.shape[0] - 1):
        t = a_list[inverse[k]] @ t + b_u_k[k]
        out[k + 1] = t
    return out


# ----------------------------------------------------------------------------------------------
# bench: drive cycles and boundary temperatures
# ----------------------------------------------------------------------------------------------

class CycleStyle(NamedTuple):
    """How a stretch of a drive session looks."""
    hold_scale: float        # multiplies the random hold durations, 1
    load: float              # mean share of the torque envelope of a working point, 1
    p_idle: float            # chance that the next point is an idle phase (0 rpm, 0 Nm), 1
    p_brake: float           # chance that a working point brakes (negative torque), 1


STYLES = {
    "steady": CycleStyle(hold_scale=1.0, load=0.45, p_idle=0.12, p_brake=0.2),
    "dynamic": CycleStyle(hold_scale=0.25, load=0.45, p_idle=0.08, p_brake=0.3),
    "heavy": CycleStyle(hold_scale=0.6, load=0.65, p_idle=0.06, p_brake=0.2),
    "light": CycleStyle(hold_scale=1.5, load=0.20, p_idle=0.25, p_brake=0.15),
}


def drive_cycle(rng: np.random.Generator, stretches, t_coolant, t_ambient, params: BenchParams,
                dt: float = SAMPLE_PERIOD_S, table=None):
    """Bench set points ``(speed_rpm, torque_cmd)``, each ``(N,)``, ``N = sum`` of the stretch lengths.

    ``stretches`` is a list of ``(CycleStyle, n_samples)``; ``t_coolant``, ``t_ambient`` are the
    boundary traces ``(N,)`` in degC. Operating points are held for log-uniform random durations and
    ramped linearly between them (speed and torque ramp rates drawn per change), with idle phases.
    A point whose steady state (at the coolant of that moment) would take the winding above
    ``rating_winding`` or the magnet above ``rating_pm`` is an overload point: it is held at most
    ``overload_hold_max_s`` and followed by a cool-down point (idle or light load), as a bench
    operator protects the motor. The torque is finally clipped to the envelope at the actual speed.
    """
    table = envelope_table(params) if table is None else table
    ends = np.cumsum([n for _, n in stretches]) * dt
    n_samples = int(round(ends[-1] / dt))
    t_knots, n_knots, tq_knots = [0.0], [0.0], [0.0]
    log_hold = np.log([params.hold_min_s, params.hold_max_s])
    cool_down = False
    while t_knots[-1] < ends[-1]:
        now = min(int(t_knots[-1] / dt), n_samples - 1)
        style = stretches[int(np.searchsorted(ends, t_knots[-1], side="right"))][0]
        hold = style.hold_scale * math.exp(rng.uniform(*log_hold))
        if rng.random() < style.p_idle or (cool_down and rng.random() < 0.5):
            speed, torque, hold = 0.0, 0.0, rng.uniform(60.0, 900.0)
            cool_down = False
        else:
            speed = params.n_max * rng.beta(1.3, 1.3) if rng.random() > 0.05 else 0.0
            load = min(style.load, 0.15) if cool_down else style.load
            share = rng.beta(2.0, 2.0 * (1.0 - load) / load)
            limit = float(torque_envelope(speed, params, table))
            sign = -1.0 if rng.random() < style.p_brake else 1.0
            torque = sign * share * (limit if sign > 0 else min(limit, -params.t_min))
            hot = operating_steady_state(*operating_point(torque, speed, params), speed,
                                         t_coolant[now], t_ambient[now], params)
            cool_down = bool(hot[WINDING] > params.rating_winding or hot[PM] > params.rating_pm)
            if cool_down:
                hold = min(hold, rng.uniform(10.0, params.overload_hold_max_s))
        ramp = max(abs(speed - n_knots[-1]) / rng.uniform(*params.speed_ramp),
                   abs(torque - tq_knots[-1]) / rng.uniform(*params.torque_ramp), 1.0)
        t_knots += [t_knots[-1] + ramp, t_knots[-1] + ramp + hold]
        n_knots += [speed, speed]
        tq_knots += [torque, torque]
    t = np.arange(n_samples) * dt
    speed = np.interp(t, t_knots, n_knots)
    torque = np.interp(t, t_knots, tq_knots)
    limit = 0.98 * torque_envelope(speed, params, table)
    return speed, np.clip(torque, -np.minimum(limit, -params.t_min), limit)


def coolant_trace(rng: np.random.Generator, n_samples: int, params: BenchParams,
                  dt: float = SAMPLE_PERIOD_S) -> np.ndarray:
    """Coolant temperature, degC, ``(n_samples,)``: random set points held 15-90 min, tracked by the
    bench's coolant controller as a first-order lag, plus a slow drift of a few tenths of a K."""
    switches, targets = [0], [rng.uniform(*params.coolant_range)]
    while switches[-1] < n_samples:
        switches.append(switches[-1] + int(60.0 * rng.uniform(*params.coolant_hold_min) / dt))
        targets.append(rng.uniform(*params.coolant_range))
    t = np.arange(n_samples) * dt
    return coolant_response(switches[:-1], targets[:-1], n_samples, params, dt) \
        + _slow_drift(rng, t, amplitude=0.4, periods_s=(1200.0, 5400.0))


def coolant_response(switches, targets, n_samples: int, params: BenchParams,
                     dt: float = SAMPLE_PERIOD_S) -> np.ndarray:
    """Coolant temperature under piecewise-constant set points, degC, ``(n_samples,)``: set point
    ``targets[j]`` from sample ``switches[j]`` on (``switches[0] == 0``, where the coolant starts at
    ``targets[0]``), reached by a first-order lag with time constant ``coolant_tau_s``."""
    out = np.empty(n_samples)
    value = targets[0]
    bounds = list(switches) + [n_samples]
    for start, stop, target in zip(bounds[:-1], bounds[1:], targets):
        tau = np.arange(stop - start) * dt
        out[start:stop] = target + (value - target) * np.exp(-tau / params.coolant_tau_s)
        value = target + (value - target) * math.exp(-(stop - start) * dt / params.coolant_tau_s)
    return out


def ambient_trace(rng: np.random.Generator, n_samples: int, params: BenchParams,
                  dt: float = SAMPLE_PERIOD_S) -> np.ndarray:
    """Ambient temperature of the bench room, degC, ``(n_samples,)``: a base value plus slow drift."""
    t = np.arange(n_samples) * dt
    return rng.uniform(*params.ambient_range) + _slow_drift(rng, t, amplitude=1.2,
                                                            periods_s=(2400.0, 14400.0))


def _slow_drift(rng: np.random.Generator, t: np.ndarray, amplitude: float, periods_s) -> np.ndarray:
    """Sum of three slow sinusoids with random periods and phases, peak <= ``amplitude``."""
    periods = rng.uniform(*periods_s, size=3)
    phases = rng.uniform(0.0, 2.0 * math.pi, size=3)
    weights = rng.dirichlet(np.ones(3)) * amplitude
    return (weights * np.sin(2.0 * math.pi * t[:, None] / periods + phases)).sum(axis=1)


def initial_state(rng: np.random.Generator, t_coolant: float, t_ambient: float,
                  params: BenchParams, table=None) -> np.ndarray:
    """Node temperatures at the start of a profile, degC, ``(4,)``: a cold start near the coolant
    (rotor between coolant and ambient) or a warm restart partway to a random load's steady state."""
    if rng.random() < 0.5:
        cold = np.full(4, t_coolant) + rng.normal(0.0, 0.5, 4)
        cold[PM] = t_coolant + rng.uniform(0.2, 0.6) * (t_ambient - t_coolant)
        return cold
    speed = rng.uniform(500.0, 4000.0)
    torque = rng.uniform(0.2, 0.5) * float(torque_envelope(speed, params, table))
    hot = operating_steady_state(*operating_point(torque, speed, params), speed, t_coolant, t_ambient, params)
    return t_coolant + rng.uniform(0.2, 0.8) * (hot - t_coolant)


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


def _profile_styles(pid: int, rng: np.random.Generator, n_samples: int) -> list[tuple[CycleStyle, int]]:
    """Styles of the stretches of a profile. Profile 65 (plotted) is scripted rich: a demanding
    first half, then two hours of light load over which the motor cools evenly, then a dynamic end."""
    if pid == 65:
        fractions = (("dynamic", 0.25), ("heavy", 0.2), ("light", 0.45))
        head = [(STYLES[name], int(f * n_samples)) for name, f in fractions]
        return head + [(STYLES["dynamic"], n_samples - sum(n for _, n in head))]
    names = list(STYLES)
    stretches, left = [], n_samples
    while left > 0:
        take = min(left, int(rng.uniform(0.3, 1.0) * n_samples))
        stretches.append((STYLES[names[rng.integers(len(names))]], take))
        left -= take
    return stretches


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
    if pid == 65:                       # scripted: warm, hot, then falling over the cool-down
        hour = int(3600.0 / SAMPLE_PERIOD_S)
        coolant = coolant_response([0, hour // 2, int(1.8 * hour), int(2.8 * hour)],
                                   [30.0, 55.0, 40.0, 25.0], n_samples, params)
    else:
        coolant = coolant_trace(rng, n_samples, params)
    ambient = ambient_trace(rng, n_samples, params)
    speed, torque_cmd = drive_cycle(rng, _profile_styles(pid, rng, n_samples), coolant, ambient,
                                    params, table=table)
    i_d, i_q = operating_point(torque_cmd, speed, params)
    temps = simulate_thermal(initial_state(rng, coolant[0], ambient[0], params, table), i_d, i_q, speed,
                             coolant, ambient, params)
    u_d, u_q = dq_voltages(i_d, i_q, speed, temps[:, WINDING], params)
    torque = torque_from_currents(i_d, i_q, params)

    def noisy(x, abs_sigma, rel_sigma=0.0):
        return x + rng.standard_normal(x.shape) * (abs_sigma + rel_sigma * np.abs(x))

    p = params
    columns = {
        "u_q": noisy(u_q, p.noise_voltage_abs, p.noise_voltage_rel),
        "coolant": noisy(coolant, p.noise_temp),
        "stator_winding": noisy(temps[:, WINDING], p.noise_temp),
        "u_d": noisy(u_d, p.noise_voltage_abs, p.noise_voltage_rel),
        "stator_tooth": noisy(temps[:, TOOTH], p.noise_temp),
        "motor_speed": noisy(speed, p.noise_speed_abs, p.noise_speed_rel),
        "i_d": noisy(i_d, p.noise_current_abs, p.noise_current_rel),
        "i_q": noisy(i_q, p.noise_current_abs, p.noise_current_rel),
        "pm": noisy(temps[:, PM], p.noise_temp),
        "stator_yoke": noisy(temps[:, YOKE], p.noise_temp),
        "ambient": noisy(ambient, p.noise_temp),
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
