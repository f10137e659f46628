"""The thermal network (E9)-(E12): a 4-node lumped-parameter network (Wallscheid & Böcker 2016) with
speed-dependent convective paths, its steady states and time constants, and its exact
zero-order-hold step. Node order: ``bench_params.NODES = (pm, stator_yoke, stator_tooth, stator_winding)``."""
from __future__ import annotations

import numpy as np

from complexndm_core.data.bench_params import PM, SAMPLE_PERIOD_S, TOOTH, WINDING, YOKE, BenchParams
from complexndm_core.data.machine import copper_loss_coefficients, node_losses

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
    return 1.0 / np.linalg.eigvalsh(scaled_network(speed_rpm, cu_slope, params))[..., ::-1]


def scaled_network(speed_rpm, cu_slope, params: BenchParams) -> np.ndarray:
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
    lam, v = np.linalg.eigh(scaled_network(speed_rpm, cu_slope, params))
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

