r"""Compiled kernels of the digital twin: state layout, packed parameters, RHS, RK4, sensors.

Everything the hot loop touches lives in this module, except the slider-crank kinematics
it shares with the controllers (:mod:`tumourmimic.rig._kinematics_kernels`);
:func:`tumourmimic._kernel_cache.guard_kernel_cache` drops the cached kernels when that
module, the port layout or the rig constants change.

State
-----
A float64 array of shape ``(3, NSTATE)``, one row per cylinder (cylinder 1, 2, 3 = row
0, 1, 2), columns named once here::

    X        m      piston position from the A-side end, 0 <= x <= L
    V        m/s    piston velocity x'
    Z        m      LuGre bristle deflection z
    P_A      Pa     chamber A pressure (absolute)
    P_B      Pa     chamber B pressure (absolute)
    M_A      kg     air mass in chamber A
    M_B      kg     air mass in chamber B
    SPOOL_A  1      spool position of valve A (lagged, saturated input), in [-1, 1]
    SPOOL_B  1      spool position of valve B
    SPOOL_VA 1/s    spool velocity of valve A (0 with the first-order spool)
    SPOOL_VB 1/s    spool velocity of valve B

Parameters
----------
:func:`pack_params` flattens a :class:`~tumourmimic.rig.params.RigParams` into one float64
vector with named slots (:class:`tumourmimic._layout.Slots`): top-level entries ``G_*``,
the mechanism block at ``G_KIN`` (``KN_*`` of :mod:`tumourmimic.rig._kinematics_kernels`),
one block per cylinder at ``G_CYL + N_TC * i`` with offsets ``TC_*``, one block per valve
at ``G_VALVE + N_TV * k`` with offsets ``TV_*`` (valve order 1A, 1B, 2A, 2B, 3A, 3B).
Every constant the right-hand side needs is precomputed there (reciprocals,
``C_max rho_0 sqrt(T_0/T_S)``, the laminar-region coefficients), so the kernels do no
setup work and never allocate inside their loops.

Model (per cylinder i, see :func:`rhs`)
---------------------------------------
.. math::

    m \ddot x &= A_A p_A - A_B p_B - p_0 (A_A - A_B) - F_{fric} - F_{load} - F_{stop} \\
    \dot z &= v - \sigma_0 |v| z / g(v), \quad
        g(v) = F_C + (F_S - F_C) e^{-(v/v_s)^2} \\
    F_{fric} &= \sigma_0 z + \sigma_1 \dot z + \sigma_2 v \\
    \dot p_A &= \frac{n}{V_A} (R T_S \dot m_A - p_A A_A \dot x), \quad
        V_A = V_{A0} + A_A x \\
    \dot p_B &= \frac{n}{V_B} (R T_S \dot m_B + p_B A_B \dot x), \quad
        V_B = V_{B0} + A_B (L - x) \\
    \ddot s &= 2 \zeta \omega_n \left(\mathrm{sat}_{v_{max}}\big(\tfrac{\omega_n}{2\zeta}
        (\mathrm{sat}(u) - s)\big) - \dot s\right)
        \quad \text{(second-order spool; first-order: } \dot s = (\mathrm{sat}(u) - s) / \tau)

The second-order spool is a velocity loop (rate :math:`2\zeta\omega_n`) behind a
position loop (gain :math:`\omega_n / 2\zeta`) whose velocity demand saturates at
:math:`v_{max}`: linearised, :math:`\ddot s + 2\zeta\omega_n \dot s + \omega_n^2 s =
\omega_n^2 u`; and :math:`|\dot s| \le v_{max}` always (a first-order response to a
bounded demand), so a full stroke takes at least :math:`2 / v_{max}`. The orifice opening
saturates at a fully open spool (the overshoot of a step past :math:`|s| = 1` adds no flow).

with the valve mass flows of :func:`valve_mass_flow` and the gravity load of
:func:`gravity_loads`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from tumourmimic._kernel_cache import guard_kernel_cache
from tumourmimic._layout import Slots
from tumourmimic.rig import _kinematics_kernels, ports
from tumourmimic.rig import params as rig_params
from tumourmimic.rig._kinematics_kernels import (
    CR_A,
    CR_COS_G0,
    CR_R,
    CR_S_HOME,
    CR_SIN_G0,
    CR_X_HOME,
    KN_CRANK,
    KN_ROD_HOME,
    KN_X3_HOME,
    N_CR,
    N_KN,
    crank_angle,
    crank_angle_at,
    pack_kinematics,
)
from tumourmimic.rig.params import N_CYLINDERS, N_VALVES, RigParams
from tumourmimic.rig.ports import SENSOR_ALPHA, SENSOR_BETA, SENSOR_PRESSURE0, SENSOR_X3

# ------------------------------------------------------------------ per-cylinder state
#: Columns of the state, the twin's public names (:mod:`tumourmimic.twin` exports them).
STATE_NAMES = ("X", "V", "Z", "P_A", "P_B", "M_A", "M_B", "SPOOL_A", "SPOOL_B", "SPOOL_VA",
               "SPOOL_VB")
X, V, Z, P_A, P_B, M_A, M_B, SPOOL_A, SPOOL_B, SPOOL_VA, SPOOL_VB = range(len(STATE_NAMES))
NSTATE = len(STATE_NAMES)

# ------------------------------------------------------------------ per-cylinder block
_tc = Slots("TC_")
TC_AREA_A = _tc()        # m^2, A_A
TC_AREA_B = _tc()        # m^2, A_B
TC_STROKE = _tc()        # m, L
TC_VA0 = _tc()           # m^3, dead volume A
TC_VB0 = _tc()           # m^3, dead volume B
TC_INV_MASS = _tc()      # 1/kg, 1 / m
TC_AMB_FORCE = _tc()     # N, p_0 (A_A - A_B)
TC_SIGMA0 = _tc()        # N/m
TC_SIGMA1 = _tc()        # N s/m
TC_SIGMA2 = _tc()        # N s/m
TC_F_COULOMB = _tc()     # N
TC_F_STRIBECK = _tc()    # N, F_S - F_C
TC_INV_VS2 = _tc()       # s^2/m^2, 1 / v_s^2
TC_K_STOP = _tc()        # N/m
TC_D_STOP = _tc()        # N s/m
TC_CLAMPED = _tc()       # 1.0 when the piston is held (blocked-piston experiments), else 0.0
N_TC = _tc.size

# ------------------------------------------------------------------ per-valve block
_tv = Slots("TV_")
TV_C_RHO = _tv()         # kg/(s Pa), C_max rho_0 sqrt(T_0 / T_S)
TV_C_LEAK = _tv()        # kg/(s Pa), leakage_fraction * C_max rho_0 sqrt(T_0 / T_S)
TV_B = _tv()             # 1, critical pressure ratio b
TV_INV_1MB = _tv()       # 1, 1 / (1 - b)
TV_R_LAM = _tv()         # 1, pressure ratio where the laminar region begins
TV_LAM_C1 = _tv()        # 1, psi = c1 w + c2 w^2 for w = 1 - r < 1 - r_lam
TV_LAM_C2 = _tv()        # 1
TV_INV_TAU = _tv()       # 1/s, 1 / spool time constant (first-order spool)
TV_DEAD = _tv()          # 1, dead zone d
TV_INV_1MD = _tv()       # 1, 1 / (1 - d)
TV_SPOOL_ORDER2 = _tv()  # 1.0: second-order spool, 0.0: first-order
TV_SPOOL_RATE = _tv()    # 1/s, 2 zeta w_n, the spool's velocity-loop rate
TV_SPOOL_KPOS = _tv()    # 1/s, w_n / (2 zeta), its position-loop gain
TV_SPOOL_VMAX = _tv()    # 1/s, slew limit 2 / full-stroke time
N_TV = _tv.size

# ------------------------------------------------------------------ the parameter vector
_g = Slots("G_")
G_P_SUPPLY = _g()        # Pa, supply pressure (absolute)
G_P_AMB = _g()           # Pa, ambient pressure
G_RT = _g()              # J/kg, R_L T_S (chamber air at the supply temperature)
G_N_POLY = _g()          # 1, polytropic exponent n
G_FG_LR = _g()           # N, gravity force on the payload m_p g d, LR component
G_FG_AP = _g()           # N, AP component
G_FG_CC = _g()           # N, CC component
G_ENC_QUANTUM = _g()     # rad, 2 pi / encoder counts per revolution
G_POS_NOISE = _g()       # m, 1-sigma position-sensor noise
G_POS_RES = _g()         # m, position-sensor quantum (0: no quantisation)
G_P_NOISE = _g()         # Pa, 1-sigma pressure-sensor noise
G_P_RES = _g()           # Pa, pressure ADC quantum (0: no quantisation)
G_INV_P_SUPPLY = _g()    # 1/Pa, 1 / p_S
G_INV_P_AMB = _g()       # 1/Pa, 1 / p_0
G_KIN = _g(N_KN)         # the mechanism (slider-cranks, rod), KN_* of rig._kinematics_kernels
G_CYL = _g(N_TC * N_CYLINDERS)   # cylinder i at G_CYL + N_TC i (TC_*)
G_VALVE = _g(N_TV * N_VALVES)    # valve k at G_VALVE + N_TV k (TV_*)
NPARAM = _g.size

#: Width ``1 - r_lam`` of the laminar region of the ISO 6358 flow function (see
#: :func:`laminar_coefficients`): below a pressure drop of 0.1 % of the upstream pressure
#: (100-300 Pa here, about the pressure-sensor noise) the flow is a smooth polynomial in the
#: pressure drop instead of the square-root law with its infinite slope at r -> 1.
LAMINAR_WIDTH = 1e-3


def laminar_coefficients(b: float) -> tuple[float, float, float]:
    """Regularisation of the ISO 6358 flow function near a vanishing pressure drop.

    The subsonic branch :math:`\\psi(r) = \\sqrt{1 - ((r - b)/(1 - b))^2}` has an infinite
    slope at :math:`r \\to 1`, which makes the chamber pressure equation infinitely stiff at
    equilibrium. For :math:`w = 1 - r < w_l` it is replaced by

    .. math::

        \\psi(r) = c_1 w + c_2 w^2,

    with :math:`c_1, c_2` chosen so that value and slope match the square-root law at
    :math:`w = w_l` (:math:`C^1`) and :math:`\\psi(1) = 0`; the polynomial is monotone on
    :math:`[0, w_l]`. :math:`w_l = \\min(10^{-3}, (1 - b)/2)`.

    Parameters
    ----------
    b : float, critical pressure ratio, 0 < b < 1

    Returns
    -------
    r_lam, c1, c2 : float
        Ratio where the laminar region starts and the two coefficients.
    """
    w_l = min(LAMINAR_WIDTH, 0.5 * (1.0 - b))
    r_l = 1.0 - w_l
    y = (r_l - b) / (1.0 - b)
    psi_l = math.sqrt(1.0 - y * y)
    dpsi_dw = y / (psi_l * (1.0 - b))
    c2 = (dpsi_dw * w_l - psi_l) / (w_l * w_l)
    c1 = psi_l / w_l - c2 * w_l
    return r_l, c1, c2


def pack_params(params: RigParams) -> np.ndarray:
    """Flatten rig parameters into the kernels' parameter vector.

    Parameters
    ----------
    params : RigParams
        The rig (SI units), usually the twin's true rig from
        :func:`~tumourmimic.rig.mismatch.apply_mismatch`.

    Returns
    -------
    ndarray, shape (NPARAM,), float64
        Indexed by the ``G_*``, ``G_CYL + N_TC * i + TC_*`` and
        ``G_VALVE + N_TV * k + TV_*`` names of this module. No piston is clamped.
    """
    # NaN until written: a slot the packer forgot shows up in the tests.
    p = np.full(NPARAM, np.nan)
    pn = params.pneumatics
    p[G_P_SUPPLY] = pn.supply_pressure_pa
    p[G_P_AMB] = pn.ambient_pressure_pa
    p[G_RT] = pn.gas_constant_j_kg_k * pn.supply_temperature_k
    p[G_N_POLY] = pn.polytropic_exponent
    weight = params.load.payload_mass_kg * params.load.gravity_m_s2
    p[G_FG_LR], p[G_FG_AP], p[G_FG_CC] = (weight * d for d in params.load.gravity_direction)
    pack_kinematics(params.geometry, p, G_KIN)
    se = params.sensors
    p[G_ENC_QUANTUM] = 2.0 * math.pi / se.encoder_counts_per_rev
    p[G_POS_NOISE] = se.position_noise_m
    p[G_POS_RES] = se.position_resolution_m
    p[G_P_NOISE] = se.pressure_noise_pa
    p[G_P_RES] = se.pressure_resolution_pa
    p[G_INV_P_SUPPLY] = 1.0 / pn.supply_pressure_pa
    p[G_INV_P_AMB] = 1.0 / pn.ambient_pressure_pa

    for i, c in enumerate(params.cylinders):
        o = G_CYL + N_TC * i
        p[o + TC_AREA_A] = c.area_a_m2
        p[o + TC_AREA_B] = c.area_b_m2
        p[o + TC_STROKE] = c.stroke_m
        p[o + TC_VA0] = c.dead_volume_a_m3
        p[o + TC_VB0] = c.dead_volume_b_m3
        p[o + TC_INV_MASS] = 1.0 / c.reduced_mass_kg
        p[o + TC_AMB_FORCE] = pn.ambient_pressure_pa * (c.area_a_m2 - c.area_b_m2)
        p[o + TC_SIGMA0] = c.lugre_sigma0_n_m
        p[o + TC_SIGMA1] = c.lugre_sigma1_n_s_m
        p[o + TC_SIGMA2] = c.lugre_sigma2_n_s_m
        p[o + TC_F_COULOMB] = c.coulomb_force_n
        p[o + TC_F_STRIBECK] = c.static_force_n - c.coulomb_force_n
        p[o + TC_INV_VS2] = 1.0 / c.stribeck_velocity_m_s**2
        p[o + TC_K_STOP] = c.end_stop_stiffness_n_m
        p[o + TC_D_STOP] = c.end_stop_damping_n_s_m
        p[o + TC_CLAMPED] = 0.0

    temp_factor = math.sqrt(pn.iso6358_reference_temperature_k / pn.supply_temperature_k)
    for k, v in enumerate(params.valves):
        o = G_VALVE + N_TV * k
        c_rho = v.sonic_conductance_max_m3_s_pa * pn.iso6358_reference_density_kg_m3 * temp_factor
        p[o + TV_C_RHO] = c_rho
        p[o + TV_C_LEAK] = v.leakage_fraction * c_rho
        b = v.critical_pressure_ratio
        p[o + TV_B] = b
        p[o + TV_INV_1MB] = 1.0 / (1.0 - b)
        p[o + TV_R_LAM], p[o + TV_LAM_C1], p[o + TV_LAM_C2] = laminar_coefficients(b)
        p[o + TV_INV_TAU] = 1.0 / v.spool_time_constant_s
        p[o + TV_DEAD] = v.dead_zone
        p[o + TV_INV_1MD] = 1.0 / (1.0 - v.dead_zone)
        omega = 2.0 * math.pi * v.spool_bandwidth_hz
        p[o + TV_SPOOL_ORDER2] = 1.0 if v.spool_model == "second-order" else 0.0
        p[o + TV_SPOOL_RATE] = 2.0 * v.spool_damping * omega
        p[o + TV_SPOOL_KPOS] = omega / (2.0 * v.spool_damping)
        p[o + TV_SPOOL_VMAX] = 2.0 / v.spool_full_stroke_s
    return p


def cylinder_offset(cylinder: int) -> int:
    """Start of the parameter block of ``cylinder`` (0, 1, 2) in the packed vector."""
    return G_CYL + N_TC * cylinder


def valve_offset(valve: int) -> int:
    """Start of the parameter block of ``valve`` (0..5, order 1A, 1B, 2A, 2B, 3A, 3B)."""
    return G_VALVE + N_TV * valve


# ====================================================================== compiled kernels

#: Compiler flags for the arithmetic kernels: every fast-math relaxation except the
#: "no NaN / no inf" assumptions, so that a blown-up state still shows up as NaN.
FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}

#: m, penetration over which the end-stop damping ramps up from zero. A damper that acts
#: in full the moment the stop is touched makes the force jump by D v at contact; the ramp
#: keeps the right-hand side continuous (Radau and RK4 then agree through an impact).
STOP_DAMPING_RAMP_M = 1e-5

#: Largest product of step and LuGre bristle rate sigma0 |v| / F_C that one RK4 step may
#: take. At high sliding speed the bristle equation becomes stiff (rate ~ 3e4 1/s at
#: 1 m/s); a fixed step is then split into as many equal parts as needed, so that RK4
#: stays accurate (its stability limit is 2.78). At controlled speeds (< 0.3 m/s) no
#: step is ever split at the default 0.1 ms step.
BRISTLE_RATE_STEP_MAX = 1.0

_jit = numba.njit(cache=True, fastmath=FASTMATH)
# Scalar helpers are inlined at numba level (their arguments are floats only, so inlining
# adds no reference counting).
_jit_inline = numba.njit(cache=True, fastmath=FASTMATH, inline="always")
_jit_exact = numba.njit(cache=True)
# The integrator's kernels allocate nothing; without the numba runtime (_nrt=False) a call
# between them passes its arrays without the atomic reference-count increments and
# decrements numba adds otherwise (about 500 per simulated millisecond, the largest cost
# of the loop otherwise; the arithmetic is unchanged). A kernel that
# allocated would fail to compile with this flag, so it also guards the "no allocation"
# rule of the hot loop.
_jit_noalloc = numba.njit(cache=True, fastmath=FASTMATH, _nrt=False)
# The integrator's inner functions (rhs, the gravity load, the RK4 stage, the step loop)
# are inlined at numba level into advance_work / advance_contacts: one function per
# sample for LLVM, no call with a dozen array structs per right-hand side. numba
# compiles inlined code with the CALLER's flags, so they are only inlined into kernels
# with the same FASTMATH flags; kernels without fast-math call advance_work.
_jit_noalloc_inline = numba.njit(cache=True, fastmath=FASTMATH, _nrt=False, inline="always")


@_jit_inline
def gravity_loads(x1: float, x2: float, x3: float, p: np.ndarray) -> tuple[float, float, float]:
    r"""Cylinder load forces of the payload's weight, ``F_load = -J^T (m_p g d)``.

    With :math:`r = l (\sin\beta, -\sin\alpha\cos\beta, \cos\alpha\cos\beta)`,
    :math:`l = l_{home} + x_3 - x_{3,home}` and the composite Jacobian
    :math:`J = \partial r / \partial x_C` (virtual work), the generalised force of gravity
    on cylinder i is :math:`Q_i = (m_p g d) \cdot \partial r / \partial x_i`; the
    mechanics carries :math:`-F_{load} = Q`. :func:`rhs` evaluates it at every call, so
    the load follows the configuration continuously.

    Parameters
    ----------
    x1, x2, x3 : float, m, cylinder positions
    p : packed parameters

    Returns
    -------
    F1, F2, F3 : float, N, the load forces ``F_load`` of the three cylinders
    """
    c1 = G_KIN + KN_CRANK
    c2 = c1 + N_CR
    ca, sa, da = crank_angle(x1, p[c1 + CR_A], p[c1 + CR_R], p[c1 + CR_COS_G0],
                             p[c1 + CR_SIN_G0], p[c1 + CR_S_HOME], p[c1 + CR_X_HOME])
    cb, sb, db = crank_angle(x2, p[c2 + CR_A], p[c2 + CR_R], p[c2 + CR_COS_G0],
                             p[c2 + CR_SIN_G0], p[c2 + CR_S_HOME], p[c2 + CR_X_HOME])
    length = p[G_KIN + KN_ROD_HOME] + (x3 - p[G_KIN + KN_X3_HOME])
    f_lr = p[G_FG_LR]
    f_ap = p[G_FG_AP]
    f_cc = p[G_FG_CC]
    # dr/dalpha = l (0, -ca cb, -sa cb); dr/dbeta = l (cb, sa sb, -ca sb);
    # dr/dl = (sb, -sa cb, ca cb)
    q1 = length * (-f_ap * ca * cb - f_cc * sa * cb) * da
    q2 = length * (f_lr * cb + f_ap * sa * sb - f_cc * ca * sb) * db
    q3 = f_lr * sb - f_ap * sa * cb + f_cc * ca * cb
    return -q1, -q2, -q3


@_jit_inline
def _psi(r: float, b: float, inv_1mb: float, r_lam: float, c1: float, c2: float) -> float:
    # ISO 6358 flow function with the C^1 laminar region near r = 1 (laminar_coefficients).
    if r <= b:
        return 1.0
    if r < r_lam:
        y = (r - b) * inv_1mb
        return math.sqrt(1.0 - y * y)
    w = 1.0 - r
    return w * (c1 + c2 * w)


@_jit_inline
def _valve_flow(spool: float, p_chamber: float, p_supply: float, p_amb: float,
                inv_p_supply: float, inv_p_amb: float, c_rho: float, c_leak: float,
                dead: float, inv_1md: float, b: float, inv_1mb: float, r_lam: float,
                c1: float, c2: float) -> float:
    # Scalar arguments only: array arguments of an inlined helper cost reference-count
    # updates (atomic operations) at every call, which dominated the RHS. The supply-side
    # and exhaust-side ISO 6358 flows share one reciprocal of the chamber pressure; the
    # upstream side of each is whichever pressure is higher (back flow is possible when
    # the piston compresses a chamber above supply).
    a = min(abs(spool), 1.0)
    opening = (a - dead) * inv_1md if a > dead else 0.0
    c_open = c_rho * opening
    c_supply = c_leak
    c_exhaust = c_leak
    if spool > 0.0:
        c_supply += c_open
    else:
        c_exhaust += c_open
    if p_chamber <= 0.0:
        # Unphysical (vacuum), but keeps a diverging state finite: both sides choked inwards.
        return c_supply * p_supply + c_exhaust * p_amb
    inv_pc = 1.0 / p_chamber
    if p_supply >= p_chamber:
        q_supply = p_supply * _psi(p_chamber * inv_p_supply, b, inv_1mb, r_lam, c1, c2)
    else:
        q_supply = -p_chamber * _psi(p_supply * inv_pc, b, inv_1mb, r_lam, c1, c2)
    if p_chamber >= p_amb:
        q_exhaust = p_chamber * _psi(p_amb * inv_pc, b, inv_1mb, r_lam, c1, c2)
    else:
        q_exhaust = -p_amb * _psi(p_chamber * inv_p_amb, b, inv_1mb, r_lam, c1, c2)
    return c_supply * q_supply - c_exhaust * q_exhaust


@_jit
def valve_mass_flow(spool: float, p_chamber: float, p: np.ndarray, k: int) -> float:
    r"""Mass flow into a chamber through its proportional valve, kg/s.

    .. math::

        a &= \max(0, (\min(|s|, 1) - d) / (1 - d)) \quad \text{(dead zone, opening rescaled)} \\
        \dot m &= (C_{leak} + C_{max} a [s > 0]) \rho_0 \sqrt{T_0/T_S}\,
                    q(p_S, p) - (C_{leak} + C_{max} a [s < 0]) \rho_0 \sqrt{T_0/T_S}\,
                    q(p, p_0), \\
        q(p_1, p_2) &= p_1 \psi(p_2 / p_1) \text{ if } p_1 \ge p_2
                    \text{ else } -p_2 \psi(p_1 / p_2)

    with :math:`C_{leak}` = leakage_fraction * C_max to supply and to ambient, and
    :math:`\psi` the ISO 6358 flow function with its laminar region (see
    :func:`laminar_coefficients`).

    Parameters
    ----------
    spool : float, spool position s in [-1, 1] (+ supply side open, - exhaust side open)
    p_chamber : float, Pa, chamber pressure
    p : packed parameters
    k : int, start of the valve's parameter block (:func:`valve_offset`)
    """
    return _valve_flow(spool, p_chamber, p[G_P_SUPPLY], p[G_P_AMB], p[G_INV_P_SUPPLY],
                       p[G_INV_P_AMB], p[k + TV_C_RHO],
                       p[k + TV_C_LEAK], p[k + TV_DEAD], p[k + TV_INV_1MD], p[k + TV_B],
                       p[k + TV_INV_1MB], p[k + TV_R_LAM], p[k + TV_LAM_C1], p[k + TV_LAM_C2])


@_jit_noalloc_inline
def rhs(state: np.ndarray, u6: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """Time derivative of the whole rig's state (see the module docstring), in place.

    Parameters
    ----------
    state : ndarray, shape (3, NSTATE), the state (SI units, layout of this module)
    u6 : ndarray, shape (6,), valve inputs ``[u_1A, u_1B, u_2A, u_2B, u_3A, u_3B]``
        (saturated to [-1, 1] here)
    p : ndarray, shape (NPARAM,), packed parameters (:func:`pack_params`)
    out : ndarray, shape (3, NSTATE), receives d state / dt
    """
    f1, f2, f3 = gravity_loads(state[0, X], state[1, X], state[2, X], p)
    p_supply = p[G_P_SUPPLY]
    p_amb = p[G_P_AMB]
    inv_p_supply = p[G_INV_P_SUPPLY]
    inv_p_amb = p[G_INV_P_AMB]
    n_poly = p[G_N_POLY]
    rt = p[G_RT]
    for i in range(N_CYLINDERS):
        f_load = f1 if i == 0 else (f2 if i == 1 else f3)
        o = G_CYL + N_TC * i
        x = state[i, X]
        v = state[i, V]
        z = state[i, Z]
        p_a = state[i, P_A]
        p_b = state[i, P_B]
        area_a = p[o + TC_AREA_A]
        area_b = p[o + TC_AREA_B]
        stroke = p[o + TC_STROKE]
        dspool = (0.0, 0.0)
        dvspool = (0.0, 0.0)
        mdot = (0.0, 0.0)
        for ch in range(2):
            kv = G_VALVE + N_TV * (2 * i + ch)
            spool = state[i, SPOOL_A + ch]
            u = min(1.0, max(-1.0, u6[2 * i + ch]))
            if p[kv + TV_SPOOL_ORDER2] != 0.0:
                w = state[i, SPOOL_VA + ch]
                vmax = p[kv + TV_SPOOL_VMAX]
                demand = min(vmax, max(-vmax, p[kv + TV_SPOOL_KPOS] * (u - spool)))
                ds = w
                dw = p[kv + TV_SPOOL_RATE] * (demand - w)
            else:
                ds = (u - spool) * p[kv + TV_INV_TAU]
                dw = 0.0
            md = _valve_flow(spool, p_a if ch == 0 else p_b, p_supply, p_amb, inv_p_supply,
                             inv_p_amb,
                             p[kv + TV_C_RHO], p[kv + TV_C_LEAK], p[kv + TV_DEAD],
                             p[kv + TV_INV_1MD], p[kv + TV_B], p[kv + TV_INV_1MB],
                             p[kv + TV_R_LAM], p[kv + TV_LAM_C1], p[kv + TV_LAM_C2])
            if ch == 0:
                dspool = (ds, dspool[1])
                dvspool = (dw, dvspool[1])
                mdot = (md, mdot[1])
            else:
                dspool = (dspool[0], ds)
                dvspool = (dvspool[0], dw)
                mdot = (mdot[0], md)

        if p[o + TC_CLAMPED] != 0.0:
            v = 0.0
            zdot = 0.0
            acc = 0.0
        else:
            sigma0 = p[o + TC_SIGMA0]
            g = p[o + TC_F_COULOMB] + p[o + TC_F_STRIBECK] * math.exp(-v * v * p[o + TC_INV_VS2])
            zdot = v - sigma0 * abs(v) * z / g
            f_fric = sigma0 * z + p[o + TC_SIGMA1] * zdot + p[o + TC_SIGMA2] * v
            f_stop = 0.0
            if x < 0.0:
                depth = -x
                f_stop = min(0.0, -p[o + TC_K_STOP] * depth
                             + p[o + TC_D_STOP] * v * min(1.0, depth / STOP_DAMPING_RAMP_M))
            elif x > stroke:
                depth = x - stroke
                f_stop = max(0.0, p[o + TC_K_STOP] * depth
                             + p[o + TC_D_STOP] * v * min(1.0, depth / STOP_DAMPING_RAMP_M))
            acc = (area_a * p_a - area_b * p_b - p[o + TC_AMB_FORCE]
                   - f_fric - f_load - f_stop) * p[o + TC_INV_MASS]

        vol_a = p[o + TC_VA0] + area_a * x
        vol_b = p[o + TC_VB0] + area_b * (stroke - x)
        # Stores last: they may alias state and p for the compiler.
        out[i, X] = v
        out[i, V] = acc
        out[i, Z] = zdot
        out[i, P_A] = n_poly * (rt * mdot[0] - p_a * area_a * v) / vol_a
        out[i, P_B] = n_poly * (rt * mdot[1] + p_b * area_b * v) / vol_b
        out[i, M_A] = mdot[0]
        out[i, M_B] = mdot[1]
        out[i, SPOOL_A] = dspool[0]
        out[i, SPOOL_B] = dspool[1]
        out[i, SPOOL_VA] = dvspool[0]
        out[i, SPOOL_VB] = dvspool[1]


@_jit_noalloc_inline
def _rk4_step(state: np.ndarray, flat: np.ndarray, u6: np.ndarray, p: np.ndarray, h: float,
              k1: np.ndarray, k2: np.ndarray, k3: np.ndarray, k4: np.ndarray,
              tmp: np.ndarray, work_flat: np.ndarray) -> None:
    # Classical RK4. ``flat`` and ``work_flat`` are 1-D views of ``state`` and of the
    # stages k1..k4, tmp (rows 0..4), made once per sample: the stage updates run as
    # plain 1-D loops.
    n = flat.shape[0]
    half = 0.5 * h
    # One call site of the inlined right-hand side (a loop over the four stages, not four
    # copies): the same arithmetic, a quarter of the code to compile.
    for stage in range(4):
        rhs(state if stage == 0 else tmp, u6, p, work_stage(k1, k2, k3, k4, stage))
        if stage < 3:
            c = h if stage == 2 else half
            for j in range(n):
                work_flat[4, j] = flat[j] + c * work_flat[stage, j]
    h6 = h / 6.0
    for j in range(n):
        flat[j] += h6 * (work_flat[0, j] + 2.0 * (work_flat[1, j] + work_flat[2, j])
                         + work_flat[3, j])


@_jit_noalloc_inline
def work_stage(k1: np.ndarray, k2: np.ndarray, k3: np.ndarray, k4: np.ndarray,
               stage: int) -> np.ndarray:
    # The stage array k1..k4 of an RK4 stage index 0..3.
    if stage == 0:
        return k1
    if stage == 1:
        return k2
    if stage == 2:
        return k3
    return k4


@_jit_noalloc_inline
def _bristle_rate(state: np.ndarray, p: np.ndarray) -> float:
    # Upper bound of the LuGre bristle rate sigma0 |v| / g(v) (g >= F_C) over the cylinders.
    rate = 0.0
    for i in range(N_CYLINDERS):
        o = G_CYL + N_TC * i
        if p[o + TC_CLAMPED] == 0.0:
            r = p[o + TC_SIGMA0] * abs(state[i, V]) / max(p[o + TC_F_COULOMB], 1e-3)
            rate = max(rate, r)
    return rate


@_jit_noalloc_inline
def _advance(state: np.ndarray, u6: np.ndarray, p: np.ndarray, dt_sample: float,
             n_substeps: int, work: np.ndarray) -> None:
    # The body of advance_work, inlined where the twin's own kernels step the rig.
    h = dt_sample / n_substeps
    flat = state.reshape(N_CYLINDERS * NSTATE)
    work_flat = work.reshape(5, N_CYLINDERS * NSTATE)
    k1 = work[0]
    k2 = work[1]
    k3 = work[2]
    k4 = work[3]
    tmp = work[4]
    for _ in range(n_substeps):
        rate_h = _bristle_rate(state, p) * h
        if rate_h <= BRISTLE_RATE_STEP_MAX:
            parts = 1
            hh = h
        else:
            parts = math.ceil(rate_h / BRISTLE_RATE_STEP_MAX)
            hh = h / parts
        for _ in range(parts):  # one call site: the stage is inlined once
            _rk4_step(state, flat, u6, p, hh, k1, k2, k3, k4, tmp, work_flat)


@_jit_noalloc
def advance_work(state: np.ndarray, u6: np.ndarray, p: np.ndarray, dt_sample: float,
                 n_substeps: int, work: np.ndarray) -> None:
    """:func:`advance` with a caller-owned work array, shape (5, 3, NSTATE): no allocation."""
    _advance(state, u6, p, dt_sample, n_substeps, work)


@_jit_noalloc
def advance_contacts(state: np.ndarray, u6: np.ndarray, p: np.ndarray, dt_sample: float,
                     n_substeps: int, work: np.ndarray, v_before: np.ndarray,
                     contact: np.ndarray) -> None:
    """:func:`advance_work` that also records end-stop contacts at every step.

    ``contact`` (2, 3): row 0 is 1.0 while piston i touches a stop (``x <= 0`` or
    ``x >= stroke``), row 1 the highest speed (m/s) at the start of a contact so far;
    ``v_before`` (3,) is scratch. Same integration as :func:`advance_work`.
    """
    h = dt_sample / n_substeps
    for _ in range(n_substeps):
        for i in range(N_CYLINDERS):
            v_before[i] = state[i, V]
        _advance(state, u6, p, h, 1, work)
        for i in range(N_CYLINDERS):
            x = state[i, X]
            stroke = p[G_CYL + N_TC * i + TC_STROKE]
            touching = x <= 0.0 or x >= stroke
            if touching and contact[0, i] == 0.0:
                speed = max(abs(v_before[i]), abs(state[i, V]))
                contact[1, i] = max(contact[1, i], speed)
            contact[0, i] = 1.0 if touching else 0.0


@_jit
def advance(state: np.ndarray, u6: np.ndarray, p: np.ndarray, dt_sample: float,
            n_substeps: int) -> None:
    """Advance the rig by one controller sample with the valve inputs held, in place.

    Classical RK4 with ``n_substeps`` equal steps ``h = dt_sample / n_substeps``; a step is
    split further only while the LuGre bristle equation is stiff
    (:data:`BRISTLE_RATE_STEP_MAX`).

    Parameters
    ----------
    state : ndarray, shape (3, NSTATE), advanced in place
    u6 : ndarray, shape (6,), valve inputs, held over the sample
    p : ndarray, shape (NPARAM,), packed parameters
    dt_sample : float, s, sample length
    n_substeps : int, >= 1
    """
    work = np.empty((5, N_CYLINDERS, NSTATE))
    advance_work(state, u6, p, dt_sample, n_substeps, work)


@_jit_exact
def _quantise(value: float, quantum: float) -> float:
    if quantum <= 0.0:
        return value
    return math.floor(value / quantum + 0.5) * quantum


@_jit_exact
def read_sensors(state: np.ndarray, p: np.ndarray, noise: np.ndarray, out: np.ndarray) -> None:
    """Sensor readings of the rig in the port layout of :mod:`tumourmimic.rig.ports`.

    .. math::

        \\alpha_m &= q_e \\,\\mathrm{round}(\\alpha / q_e), \\quad q_e = 2\\pi / N_{counts}
            \\quad (\\beta \\text{ likewise}) \\\\
        x_{3,m} &= q_x \\,\\mathrm{round}((x_3 + \\sigma_x n_0) / q_x) \\\\
        p_{m,j} &= q_p \\,\\mathrm{round}((p_j + \\sigma_p n_{1+j}) / q_p), \\quad j = 0..5

    The incremental encoders count from the home pose, where the count is referenced to the
    middle of a count, so the angle error is uniform in [-q_e/2, q_e/2]. A zero quantum
    means no quantisation.

    Parameters
    ----------
    state : ndarray, shape (3, NSTATE)
    p : ndarray, shape (NPARAM,)
    noise : ndarray, shape (7,), standard-normal draws (zeros: no noise) for the position
        sensor and the six pressure sensors
    out : ndarray, shape (9,), receives
        ``[alpha rad, beta rad, x_C3 m, p_1A, p_1B, p_2A, p_2B, p_3A, p_3B Pa abs]``
    """
    q = p[G_ENC_QUANTUM]
    ca, sa, _ = crank_angle_at(p, G_KIN + KN_CRANK, state[0, X])
    cb, sb, _ = crank_angle_at(p, G_KIN + KN_CRANK + N_CR, state[1, X])
    out[SENSOR_ALPHA] = _quantise(math.atan2(sa, ca), q)
    out[SENSOR_BETA] = _quantise(math.atan2(sb, cb), q)
    out[SENSOR_X3] = _quantise(state[2, X] + p[G_POS_NOISE] * noise[0], p[G_POS_RES])
    for i in range(N_CYLINDERS):
        pa = SENSOR_PRESSURE0 + 2 * i
        out[pa] = _quantise(state[i, P_A] + p[G_P_NOISE] * noise[1 + 2 * i], p[G_P_RES])
        out[pa + 1] = _quantise(state[i, P_B] + p[G_P_NOISE] * noise[2 + 2 * i], p[G_P_RES])


@_jit_exact
def simulate(state: np.ndarray, u_seq: np.ndarray, p: np.ndarray, dt_sample: float,
             n_substeps: int, noise: np.ndarray, states_out: np.ndarray,
             sensors_out: np.ndarray) -> None:
    """Run a valve-input sequence, recording true states and sensor readings.

    Parameters
    ----------
    state : ndarray, shape (3, NSTATE), initial state, advanced in place to the final one
    u_seq : ndarray, shape (N, 6), valve inputs, each held for ``dt_sample``
    p : ndarray, shape (NPARAM,)
    dt_sample : float, s
    n_substeps : int, RK4 steps per sample
    noise : ndarray, shape (N + 1, 7), standard-normal draws for the readings
    states_out : ndarray, shape (N + 1, 3, NSTATE), receives the states at ``k dt_sample``
    sensors_out : ndarray, shape (N + 1, 9), receives the readings at ``k dt_sample``
    """
    work = np.empty((5, N_CYLINDERS, NSTATE))
    states_out[0] = state
    read_sensors(state, p, noise[0], sensors_out[0])
    for k in range(u_seq.shape[0]):
        advance_work(state, u_seq[k], p, dt_sample, n_substeps, work)
        states_out[k + 1] = state
        read_sensors(state, p, noise[k + 1], sensors_out[k + 1])


@_jit_exact
def hold_inputs(state: np.ndarray, u6: np.ndarray, p: np.ndarray, dt_sample: float,
                n_substeps: int, noise: np.ndarray, start: np.ndarray, watch: np.ndarray,
                span: float, after: int, work: np.ndarray, sensors_out: np.ndarray) -> int:
    """Hold one valve vector sample after sample, reading the sensors, until a stop test.

    Sample ``k`` (0-based) advances the rig by ``dt_sample`` (:func:`advance_work`) and
    reads ``sensors_out[k]`` with ``noise[k]`` (:func:`read_sensors`): the same arithmetic
    as that many :meth:`~tumourmimic.twin.plant.Twin.advance` calls. The loop stops after
    the first sample ``k > after`` at which every watched reading has moved at least
    ``span`` from ``start``:

    .. math::

        |s_{k,j} - s_{0,j}| \\ge \\text{span} \\quad \\forall j \\in \\text{watch}

    (a NaN reading never passes). An empty ``watch`` or ``span = inf`` never stops: all
    rows are filled.

    Parameters
    ----------
    state : ndarray, shape (3, NSTATE), advanced in place
    u6 : ndarray, shape (6,), valve inputs held throughout
    p : ndarray, shape (NPARAM,)
    dt_sample : float, s
    n_substeps : int, RK4 steps per sample
    noise : ndarray, shape (N, 7), standard-normal draws, one row per sample
    start : ndarray, shape (9,), readings the stop test compares with (units of the port)
    watch : ndarray of int64, sensor indices of the stop test
    span : float, units of the watched readings (Pa for pressures)
    after : int, the stop test starts after this sample index
    work : ndarray, shape (5, 3, NSTATE), scratch
    sensors_out : ndarray, shape (N, 9), receives the readings after every sample

    Returns
    -------
    int
        Samples done (at most N).
    """
    n = sensors_out.shape[0]
    for k in range(n):
        advance_work(state, u6, p, dt_sample, n_substeps, work)
        read_sensors(state, p, noise[k], sensors_out[k])
        if k > after and watch.shape[0] > 0:
            moved = True
            for j in watch:
                if not abs(sensors_out[k, j] - start[j]) >= span:
                    moved = False
                    break
            if moved:
                return k + 1
    return n


guard_kernel_cache(__name__, _kinematics_kernels, ports, rig_params)
