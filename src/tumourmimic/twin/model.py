r"""The twin's model in plain numpy: the reference right-hand side and the equilibrium state.

:func:`state_derivative` is written independently of the compiled kernels (it reads the
:class:`~tumourmimic.rig.params.RigParams` directly, not the packed vector, and uses the
trigonometric form of the slider-crank), so that integrating it with scipy's ``solve_ivp``
checks the kernels, their parameter packing and the fixed-step integrator together. It is
slow (microseconds per call); use it for references and tests, never in a loop that must be
fast.

Per cylinder (state layout of :mod:`tumourmimic.twin._kernels`):

.. math::

    m \ddot x &= A_A p_A - A_B p_B - p_0 (A_A - A_B) - F_{fric} - F_{load} - F_{stop} \\
    \dot z &= v - \sigma_0 |v| z / g(v), \quad g(v) = F_C + (F_S - F_C) e^{-(v/v_s)^2},
        \quad F_{fric} = \sigma_0 z + \sigma_1 \dot z + \sigma_2 v \\
    \dot p_A &= \frac{n}{V_A} (R T_S \dot m_A - p_A A_A \dot x), \qquad
    \dot p_B = \frac{n}{V_B} (R T_S \dot m_B + p_B A_B \dot x) \\
    \dot m_A &= \dot m_{valve A}(s_A, p_A), \quad
    \ddot s_A = 2\zeta\omega_n\,(\mathrm{clip}(\tfrac{\omega_n}{2\zeta}(\mathrm{sat}(u_A) - s_A),
    \pm v_{max}) - \dot s_A) \quad \text{(B likewise)}

(a first-order spool: :math:`\dot s_A = (\mathrm{sat}(u_A) - s_A)/\tau_A`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tumourmimic.rig.params import N_CYLINDERS, RigParams
from tumourmimic.rig.slider_crank import crank_constants, crank_cosine
from tumourmimic.twin._kernels import (
    M_A,
    M_B,
    NSTATE,
    P_A,
    P_B,
    SPOOL_A,
    SPOOL_B,
    SPOOL_VA,
    SPOOL_VB,
    STOP_DAMPING_RAMP_M,
    V,
    X,
    Z,
    laminar_coefficients,
)


@dataclass(frozen=True)
class _Valve:
    c_rho: float        # kg/(s Pa), C_max rho_0 sqrt(T_0/T_S)
    c_leak: float       # kg/(s Pa)
    b: float
    r_lam: float
    lam_c1: float
    lam_c2: float
    tau: float          # s
    dead: float
    second_order: bool
    omega_n: float      # rad/s
    zeta: float
    v_max: float        # 1/s


_VALVE_CACHE: dict[int, tuple[RigParams, tuple[_Valve, ...]]] = {}


def _valves(params: RigParams) -> tuple[_Valve, ...]:
    # Cached by identity: hashing the nested frozen dataclasses would cost more than the
    # whole right-hand side.
    hit = _VALVE_CACHE.get(id(params))
    if hit is not None and hit[0] is params:
        return hit[1]
    if len(_VALVE_CACHE) > 32:
        _VALVE_CACHE.clear()
    pn = params.pneumatics
    factor = (pn.iso6358_reference_density_kg_m3
              * math.sqrt(pn.iso6358_reference_temperature_k / pn.supply_temperature_k))
    out = []
    for v in params.valves:
        r_lam, c1, c2 = laminar_coefficients(v.critical_pressure_ratio)
        c_rho = v.sonic_conductance_max_m3_s_pa * factor
        out.append(_Valve(c_rho, v.leakage_fraction * c_rho, v.critical_pressure_ratio,
                          r_lam, c1, c2, v.spool_time_constant_s, v.dead_zone,
                          v.spool_model == "second-order", 2.0 * math.pi * v.spool_bandwidth_hz,
                          v.spool_damping, 2.0 / v.spool_full_stroke_s))
    valves = tuple(out)
    _VALVE_CACHE[id(params)] = (params, valves)
    return valves


def iso6358_psi(r: float, b: float, r_lam: float, c1: float, c2: float) -> float:
    r"""ISO 6358 flow function with the laminar region near :math:`r = 1`.

    .. math::

        \psi(r) = 1 \ (r \le b), \quad \sqrt{1 - ((r - b)/(1 - b))^2} \ (b < r < r_l),
        \quad c_1 (1 - r) + c_2 (1 - r)^2 \ (r \ge r_l)

    Parameters
    ----------
    r : float, pressure ratio p_down / p_up in [0, 1]
    b : float, critical pressure ratio
    r_lam, c1, c2 : float, see :func:`~tumourmimic.twin._kernels.laminar_coefficients`
    """
    if r <= b:
        return 1.0
    if r < r_lam:
        y = (r - b) / (1.0 - b)
        return math.sqrt(1.0 - y * y)
    w = 1.0 - r
    return c1 * w + c2 * w * w


def _signed_flow(p1: float, p2: float, v: _Valve) -> float:
    if p1 >= p2:
        return p1 * iso6358_psi(p2 / p1, v.b, v.r_lam, v.lam_c1, v.lam_c2) if p1 > 0 else 0.0
    return -p2 * iso6358_psi(p1 / p2, v.b, v.r_lam, v.lam_c1, v.lam_c2)


def valve_flows(state: np.ndarray, params: RigParams) -> np.ndarray:
    r"""Mass flows into the six chambers through their valves, kg/s.

    .. math::

        \dot m = (C_{leak} + C_{max} a [s > 0]) \rho_0 \sqrt{T_0/T_S}\, q(p_S, p)
               - (C_{leak} + C_{max} a [s < 0]) \rho_0 \sqrt{T_0/T_S}\, q(p, p_0),
        \quad a = \max(0, (\min(|s|, 1) - d)/(1 - d))

    with :math:`q(p_1, p_2) = p_1 \psi(p_2/p_1)` for :math:`p_1 \ge p_2`, else
    :math:`-p_2 \psi(p_1/p_2)`.

    Parameters
    ----------
    state : ndarray, shape (3, NSTATE)
    params : RigParams

    Returns
    -------
    ndarray, shape (3, 2): ``[[m'_1A, m'_1B], [m'_2A, m'_2B], [m'_3A, m'_3B]]``
    """
    valves = _valves(params)
    ps = params.pneumatics.supply_pressure_pa
    p0 = params.pneumatics.ambient_pressure_pa
    out = np.zeros((N_CYLINDERS, 2))
    for i in range(N_CYLINDERS):
        for ch, (col_s, col_p) in enumerate(((SPOOL_A, P_A), (SPOOL_B, P_B))):
            v = valves[2 * i + ch]
            s = float(state[i, col_s])
            pc = float(state[i, col_p])
            opening = max(0.0, (min(abs(s), 1.0) - v.dead) / (1.0 - v.dead))
            c_sup = v.c_leak + (v.c_rho * opening if s > 0 else 0.0)
            c_exh = v.c_leak + (v.c_rho * opening if s <= 0 else 0.0)
            out[i, ch] = c_sup * _signed_flow(ps, pc, v) - c_exh * _signed_flow(pc, p0, v)
    return out


def _crank(x: float, params: RigParams, i: int) -> tuple[float, float]:
    # Angle and d angle / dx of the slider-crank of cylinder i (0 or 1), trigonometric form
    # (acos and sin, where the kernels use the difference formulas without trigonometry).
    a, r, g0, s_home, x_home = crank_constants(params.geometry, i)
    s = s_home + x - x_home
    theta = math.acos(float(crank_cosine(a, r, s)))
    return theta - g0, s / (a * r * math.sin(theta))


def load_forces(x_c: np.ndarray, params: RigParams) -> np.ndarray:
    r"""Cylinder load forces of the payload's weight, :math:`F_{load} = -J^T m_p g d`, N.

    Parameters
    ----------
    x_c : array-like, shape (3,), m, cylinder positions
    params : RigParams

    Returns
    -------
    ndarray, shape (3,), N
    """
    alpha, da = _crank(float(x_c[0]), params, 0)
    beta, db = _crank(float(x_c[1]), params, 1)
    geo = params.geometry
    length = geo.rod_length_home_m + float(x_c[2]) - geo.home_cylinder_position_m[2]
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    jac = np.array([
        [0.0, length * cb * db, sb],
        [-length * ca * cb * da, length * sa * sb * db, -sa * cb],
        [-length * sa * cb * da, -length * ca * sb * db, ca * cb],
    ])
    weight = params.load.payload_mass_kg * params.load.gravity_m_s2
    f_gravity = weight * np.asarray(params.load.gravity_direction)
    return -(jac.T @ f_gravity)


def state_derivative(state: np.ndarray, u6: np.ndarray, params: RigParams, *,
                     clamped: tuple[bool, bool, bool] = (False, False, False)) -> np.ndarray:
    """Time derivative of the twin's state, plain numpy (the reference model).

    Parameters
    ----------
    state : ndarray, shape (3, NSTATE), SI units, layout of :mod:`tumourmimic.twin._kernels`
    u6 : array-like, shape (6,), valve inputs (saturated to [-1, 1])
    params : RigParams, the rig
    clamped : 3 bools, pistons held in place (x' = v' = z' = 0)

    Returns
    -------
    ndarray, shape (3, NSTATE), d state / dt
    """
    state = np.asarray(state, dtype=float)
    u = np.clip(np.asarray(u6, dtype=float), -1.0, 1.0)
    pn = params.pneumatics
    rt = pn.gas_constant_j_kg_k * pn.supply_temperature_k
    n = pn.polytropic_exponent
    flows = valve_flows(state, params)
    loads = load_forces(state[:, X], params)
    valves = _valves(params)
    d = np.zeros((N_CYLINDERS, NSTATE))
    for i, c in enumerate(params.cylinders):
        x, v, z, pa, pb = (float(state[i, j]) for j in (X, V, Z, P_A, P_B))
        aa, ab, stroke = c.area_a_m2, c.area_b_m2, c.stroke_m
        for ch, (col_s, col_w) in enumerate(((SPOOL_A, SPOOL_VA), (SPOOL_B, SPOOL_VB))):
            valve = valves[2 * i + ch]
            error = u[2 * i + ch] - state[i, col_s]
            if valve.second_order:
                demand = np.clip(valve.omega_n / (2.0 * valve.zeta) * error,
                                 -valve.v_max, valve.v_max)
                d[i, col_s] = state[i, col_w]
                d[i, col_w] = 2.0 * valve.zeta * valve.omega_n * (demand - state[i, col_w])
            else:
                d[i, col_s] = error / valve.tau
        d[i, M_A], d[i, M_B] = flows[i]
        if clamped[i]:
            v = 0.0
        else:
            g = c.coulomb_force_n + (c.static_force_n - c.coulomb_force_n) * math.exp(
                -((v / c.stribeck_velocity_m_s) ** 2))
            zdot = v - c.lugre_sigma0_n_m * abs(v) * z / g
            f_fric = c.lugre_sigma0_n_m * z + c.lugre_sigma1_n_s_m * zdot + c.lugre_sigma2_n_s_m * v
            depth = max(-x, x - stroke, 0.0)
            ramp = min(1.0, depth / STOP_DAMPING_RAMP_M)
            push = c.end_stop_stiffness_n_m * depth
            if x < 0:
                f_stop = -max(0.0, push - c.end_stop_damping_n_s_m * v * ramp)
            elif x > stroke:
                f_stop = max(0.0, push + c.end_stop_damping_n_s_m * v * ramp)
            else:
                f_stop = 0.0
            force = (aa * pa - ab * pb - pn.ambient_pressure_pa * (aa - ab)
                     - f_fric - loads[i] - f_stop)
            d[i, X] = v
            d[i, V] = force / c.reduced_mass_kg
            d[i, Z] = zdot
        vol_a = c.dead_volume_a_m3 + aa * x
        vol_b = c.dead_volume_b_m3 + ab * (stroke - x)
        d[i, P_A] = n / vol_a * (rt * flows[i, 0] - pa * aa * v)
        d[i, P_B] = n / vol_b * (rt * flows[i, 1] + pb * ab * v)
    return d


def chamber_volumes(x_c: np.ndarray, params: RigParams) -> np.ndarray:
    """Chamber volumes ``V_A = V_A0 + A_A x``, ``V_B = V_B0 + A_B (L - x)``, m^3, shape (3, 2)."""
    out = np.empty((N_CYLINDERS, 2))
    for i, c in enumerate(params.cylinders):
        out[i, 0] = c.dead_volume_a_m3 + c.area_a_m2 * x_c[i]
        out[i, 1] = c.dead_volume_b_m3 + c.area_b_m2 * (c.stroke_m - x_c[i])
    return out


def equilibrium_state(params: RigParams, x_c: np.ndarray | None = None,
                      pressure_level_pa: float | None = None) -> np.ndarray:
    r"""A state at rest whose chamber pressures balance the load exactly.

    Valves closed (spools at 0), bristles relaxed (z = 0), and per cylinder

    .. math::

        A_A p_A - A_B p_B - p_0 (A_A - A_B) = F_{load}(x_C), \qquad
        \tfrac12 (p_A + p_B) = \bar p,

    with the air masses :math:`m = p V / (R T_S)`. The default level :math:`\bar p` is
    the middle of [p_0, p_S].

    Parameters
    ----------
    params : RigParams
    x_c : array-like, shape (3,), m, cylinder positions; the home positions when None
    pressure_level_pa : float, Pa, mean chamber pressure

    Returns
    -------
    ndarray, shape (3, NSTATE)
    """
    pn = params.pneumatics
    x = (np.asarray(params.geometry.home_cylinder_position_m, dtype=float) if x_c is None
         else np.asarray(x_c, dtype=float).reshape(3))
    level = (0.5 * (pn.supply_pressure_pa + pn.ambient_pressure_pa)
             if pressure_level_pa is None else float(pressure_level_pa))
    loads = load_forces(x, params)
    vols = chamber_volumes(x, params)
    rt = pn.gas_constant_j_kg_k * pn.supply_temperature_k
    state = np.zeros((N_CYLINDERS, NSTATE))
    for i, c in enumerate(params.cylinders):
        aa, ab = c.area_a_m2, c.area_b_m2
        # A_A p_A - A_B (2 level - p_A) = F + p_0 (A_A - A_B)
        pa = (loads[i] + pn.ambient_pressure_pa * (aa - ab) + 2.0 * ab * level) / (aa + ab)
        pb = 2.0 * level - pa
        state[i, X] = x[i]
        state[i, P_A] = pa
        state[i, P_B] = pb
        state[i, M_A] = pa * vols[i, 0] / rt
        state[i, M_B] = pb * vols[i, 1] / rt
    return state
