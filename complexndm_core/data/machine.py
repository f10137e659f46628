"""The electrical machine and its losses (E1)-(E8): an interior PMSM in the dq frame, its current
control (MTPA, field weakening), its torque envelope, and the copper, iron, rotor and mechanical
losses of the thermal network's nodes. ``docs/pmsm_bench.md`` gives every equation."""
from __future__ import annotations

import numpy as np

from complexndm_core.data.bench_params import RPM_TO_RAD_S, BenchParams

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

