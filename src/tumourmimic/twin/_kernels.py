r"""Compiled kernels of the digital twin: state layout, packed parameters, RHS, RK4, sensors.

Everything the hot loop touches lives in this one module, so that numba's on-disk cache
(keyed on this file) can never hold kernels compiled against an older layout.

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
vector with named indices: global entries ``G_*``, one block per cylinder at
``CYL0 + NCYL_PAR * i`` with offsets ``C_*``, one block per valve at
``VALVE0 + NVALVE_PAR * k`` with offsets ``K_*`` (valve order 1A, 1B, 2A, 2B, 3A, 3B).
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

from tumourmimic.rig.params import N_CYLINDERS, N_VALVES, RigParams

# ------------------------------------------------------------------ per-cylinder state
X, V, Z, P_A, P_B, M_A, M_B, SPOOL_A, SPOOL_B, SPOOL_VA, SPOOL_VB = range(11)
NSTATE = 11
STATE_NAMES = ("X", "V", "Z", "P_A", "P_B", "M_A", "M_B", "SPOOL_A", "SPOOL_B", "SPOOL_VA",
               "SPOOL_VB")

# ------------------------------------------------------------------ global parameters
(
    G_P_SUPPLY,      # Pa, supply pressure (absolute)
    G_P_AMB,         # Pa, ambient pressure
    G_RT,            # J/kg, R_L T_S (chamber air at the supply temperature)
    G_N_POLY,        # 1, polytropic exponent n
    G_FG_LR,         # N, gravity force on the payload m_p g d, LR component
    G_FG_AP,         # N, AP component
    G_FG_CC,         # N, CC component
    G_ROD_HOME,      # m, pivot-to-mimic distance l at the home pose
    G_X3_HOME,       # m, home position of cylinder 3 (l = l_home + x_3 - x_3,home)
    G_CRANK_A0,      # m, slider-crank a of cylinder 1 (base distance)
    G_CRANK_R0,      # m, slider-crank r of cylinder 1 (lever arm)
    G_CRANK_COS0,    # 1, cos(gamma0) of cylinder 1
    G_CRANK_SIN0,    # 1, sin(gamma0) of cylinder 1
    G_CRANK_S0,      # m, slider-crank length s at the home pose, cylinder 1
    G_CRANK_X0,      # m, home cylinder position of cylinder 1
    G_CRANK_A1,      # same for cylinder 2 (beta)
    G_CRANK_R1,
    G_CRANK_COS1,
    G_CRANK_SIN1,
    G_CRANK_S1,
    G_CRANK_X1,
    G_ENC_QUANTUM,   # rad, 2 pi / encoder counts per revolution
    G_POS_NOISE,     # m, 1-sigma position-sensor noise
    G_POS_RES,       # m, position-sensor quantum (0: no quantisation)
    G_P_NOISE,       # Pa, 1-sigma pressure-sensor noise
    G_P_RES,         # Pa, pressure ADC quantum (0: no quantisation)
    G_INV_P_SUPPLY,  # 1/Pa, 1 / p_S
    G_INV_P_AMB,     # 1/Pa, 1 / p_0
) = range(28)
NGLOBAL = 28
CRANK_STRIDE = G_CRANK_A1 - G_CRANK_A0

# ------------------------------------------------------------------ per-cylinder block
(
    C_AREA_A,        # m^2, A_A
    C_AREA_B,        # m^2, A_B
    C_STROKE,        # m, L
    C_VA0,           # m^3, dead volume A
    C_VB0,           # m^3, dead volume B
    C_INV_MASS,      # 1/kg, 1 / m
    C_AMB_FORCE,     # N, p_0 (A_A - A_B)
    C_SIGMA0,        # N/m
    C_SIGMA1,        # N s/m
    C_SIGMA2,        # N s/m
    C_F_COULOMB,     # N
    C_F_STRIBECK,    # N, F_S - F_C
    C_INV_VS2,       # s^2/m^2, 1 / v_s^2
    C_K_STOP,        # N/m
    C_D_STOP,        # N s/m
    C_CLAMPED,       # 1.0 when the piston is held (blocked-piston experiments), else 0.0
) = range(16)
NCYL_PAR = 16
CYL0 = NGLOBAL

# ------------------------------------------------------------------ per-valve block
(
    K_C_RHO,         # kg/(s Pa), C_max rho_0 sqrt(T_0 / T_S)
    K_C_LEAK,        # kg/(s Pa), leakage_fraction * C_max rho_0 sqrt(T_0 / T_S)
    K_B,             # 1, critical pressure ratio b
    K_INV_1MB,       # 1, 1 / (1 - b)
    K_R_LAM,         # 1, pressure ratio where the laminar region begins
    K_LAM_C1,        # 1, psi = c1 w + c2 w^2 for w = 1 - r < 1 - r_lam
    K_LAM_C2,        # 1
    K_INV_TAU,       # 1/s, 1 / spool time constant (first-order spool)
    K_DEAD,          # 1, dead zone d
    K_INV_1MD,       # 1, 1 / (1 - d)
    K_SPOOL_ORDER2,  # 1.0: second-order spool, 0.0: first-order
    K_SPOOL_RATE,    # 1/s, 2 zeta w_n, the spool's velocity-loop rate
    K_SPOOL_KPOS,    # 1/s, w_n / (2 zeta), its position-loop gain
    K_SPOOL_VMAX,    # 1/s, slew limit 2 / full-stroke time
) = range(14)
NVALVE_PAR = 14
VALVE0 = CYL0 + NCYL_PAR * N_CYLINDERS
NPARAM = VALVE0 + NVALVE_PAR * N_VALVES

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
        Indexed by the ``G_*``, ``CYL0 + NCYL_PAR * i + C_*`` and
        ``VALVE0 + NVALVE_PAR * k + K_*`` names of this module. No piston is clamped.
    """
    p = np.zeros(NPARAM)
    pn = params.pneumatics
    p[G_P_SUPPLY] = pn.supply_pressure_pa
    p[G_P_AMB] = pn.ambient_pressure_pa
    p[G_RT] = pn.gas_constant_j_kg_k * pn.supply_temperature_k
    p[G_N_POLY] = pn.polytropic_exponent
    weight = params.load.payload_mass_kg * params.load.gravity_m_s2
    p[G_FG_LR], p[G_FG_AP], p[G_FG_CC] = (weight * d for d in params.load.gravity_direction)
    geo = params.geometry
    p[G_ROD_HOME] = geo.rod_length_home_m
    p[G_X3_HOME] = geo.home_cylinder_position_m[2]
    for i in range(2):
        a, r, g0 = geo.base_distance_m[i], geo.lever_arm_m[i], geo.crank_angle_home_rad[i]
        base = G_CRANK_A0 + CRANK_STRIDE * i
        p[base + 0] = a
        p[base + 1] = r
        p[base + 2] = math.cos(g0)
        p[base + 3] = math.sin(g0)
        p[base + 4] = math.sqrt(a * a + r * r - 2.0 * a * r * math.cos(g0))
        p[base + 5] = geo.home_cylinder_position_m[i]
    se = params.sensors
    p[G_ENC_QUANTUM] = 2.0 * math.pi / se.encoder_counts_per_rev
    p[G_POS_NOISE] = se.position_noise_m
    p[G_POS_RES] = se.position_resolution_m
    p[G_P_NOISE] = se.pressure_noise_pa
    p[G_P_RES] = se.pressure_resolution_pa
    p[G_INV_P_SUPPLY] = 1.0 / pn.supply_pressure_pa
    p[G_INV_P_AMB] = 1.0 / pn.ambient_pressure_pa

    for i, c in enumerate(params.cylinders):
        o = CYL0 + NCYL_PAR * i
        p[o + C_AREA_A] = c.area_a_m2
        p[o + C_AREA_B] = c.area_b_m2
        p[o + C_STROKE] = c.stroke_m
        p[o + C_VA0] = c.dead_volume_a_m3
        p[o + C_VB0] = c.dead_volume_b_m3
        p[o + C_INV_MASS] = 1.0 / c.reduced_mass_kg
        p[o + C_AMB_FORCE] = pn.ambient_pressure_pa * (c.area_a_m2 - c.area_b_m2)
        p[o + C_SIGMA0] = c.lugre_sigma0_n_m
        p[o + C_SIGMA1] = c.lugre_sigma1_n_s_m
        p[o + C_SIGMA2] = c.lugre_sigma2_n_s_m
        p[o + C_F_COULOMB] = c.coulomb_force_n
        p[o + C_F_STRIBECK] = c.static_force_n - c.coulomb_force_n
        p[o + C_INV_VS2] = 1.0 / c.stribeck_velocity_m_s**2
        p[o + C_K_STOP] = c.end_stop_stiffness_n_m
        p[o + C_D_STOP] = c.end_stop_damping_n_s_m
        p[o + C_CLAMPED] = 0.0

    temp_factor = math.sqrt(pn.iso6358_reference_temperature_k / pn.supply_temperature_k)
    for k, v in enumerate(params.valves):
        o = VALVE0 + NVALVE_PAR * k
        c_rho = v.sonic_conductance_max_m3_s_pa * pn.iso6358_reference_density_kg_m3 * temp_factor
        p[o + K_C_RHO] = c_rho
        p[o + K_C_LEAK] = v.leakage_fraction * c_rho
        b = v.critical_pressure_ratio
        p[o + K_B] = b
        p[o + K_INV_1MB] = 1.0 / (1.0 - b)
        p[o + K_R_LAM], p[o + K_LAM_C1], p[o + K_LAM_C2] = laminar_coefficients(b)
        p[o + K_INV_TAU] = 1.0 / v.spool_time_constant_s
        omega = 2.0 * math.pi * v.spool_bandwidth_hz
        p[o + K_SPOOL_ORDER2] = 1.0 if v.spool_model == "second-order" else 0.0
        p[o + K_SPOOL_RATE] = 2.0 * v.spool_damping * omega
        p[o + K_SPOOL_KPOS] = omega / (2.0 * v.spool_damping)
        p[o + K_SPOOL_VMAX] = 2.0 / v.spool_full_stroke_s
        p[o + K_DEAD] = v.dead_zone
        p[o + K_INV_1MD] = 1.0 / (1.0 - v.dead_zone)
    return p


def cylinder_offset(cylinder: int) -> int:
    """Start of the parameter block of ``cylinder`` (0, 1, 2) in the packed vector."""
    return CYL0 + NCYL_PAR * cylinder


def valve_offset(valve: int) -> int:
    """Start of the parameter block of ``valve`` (0..5, order 1A, 1B, 2A, 2B, 3A, 3B)."""
    return VALVE0 + NVALVE_PAR * valve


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
# of the loop; measured 6.6 -> 3.8 us per ms, results bit-identical). A kernel that
# allocated would fail to compile with this flag, so it also guards the "no allocation"
# rule of the hot loop.
_jit_noalloc = numba.njit(cache=True, fastmath=FASTMATH, _nrt=False)
# The integrator's inner functions (rhs, the gravity load, the RK4 stage, the step loop)
# are inlined at numba level into advance_work / advance_contacts: one function per
# sample for LLVM, no call with a dozen array structs per right-hand side (measured
# 5.7 -> 4.7 us per simulated ms of the closed loop, results bit-identical). numba
# compiles inlined code with the CALLER's flags, so they are only inlined into kernels
# with the same FASTMATH flags; kernels without fast-math call advance_work.
_jit_noalloc_inline = numba.njit(cache=True, fastmath=FASTMATH, _nrt=False, inline="always")


@_jit_inline
def crank_angle(x: float, a: float, r: float, cos_g0: float, sin_g0: float, s_home: float,
                x_home: float) -> tuple[float, float, float]:
    r"""Slider-crank inverse of one rotary axis (part of T1), without trigonometric calls.

    .. math::

        s = s_{home} + (x - x_{home}), \quad
        \cos\theta = \frac{a^2 + r^2 - s^2}{2 a r}, \quad \theta = \varphi + \gamma_0,
        \quad \frac{d\varphi}{dx} = \frac{s}{a r \sin\theta}

    (the cylinder lengthens by exactly the piston travel; ``theta`` in (0, pi)), the same
    map as :func:`tumourmimic.rig.kinematics.t1`. It is kept here rather than calling
    :mod:`tumourmimic.rig._kinematics_kernels` because numba's on-disk cache of a kernel
    does not notice changes in another module's kernels it calls; the tests check both
    against each other.

    Parameters
    ----------
    x : float, m, piston position of cylinder 1 or 2
    a, r : float, m, base distance and lever arm
    cos_g0, sin_g0 : float, cosine and sine of the home crank angle gamma0
    s_home : float, m, cylinder length at the home pose
    x_home : float, m, home piston position

    Returns
    -------
    cos_phi, sin_phi : float, cosine and sine of the rod angle (alpha or beta)
    dphi_dx : float, rad/m
    """
    s = s_home + (x - x_home)
    c = (a * a + r * r - s * s) / (2.0 * a * r)
    c = min(1.0, max(-1.0, c))
    st = math.sqrt(max((1.0 - c) * (1.0 + c), 1e-300))
    # phi = theta - gamma0 by the difference formulas: no acos / sin / cos in the RHS.
    cos_phi = c * cos_g0 + st * sin_g0
    sin_phi = st * cos_g0 - c * sin_g0
    return cos_phi, sin_phi, s / (a * r * st)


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
    ca, sa, da = crank_angle(x1, p[G_CRANK_A0], p[G_CRANK_R0], p[G_CRANK_COS0],
                             p[G_CRANK_SIN0], p[G_CRANK_S0], p[G_CRANK_X0])
    cb, sb, db = crank_angle(x2, p[G_CRANK_A1], p[G_CRANK_R1], p[G_CRANK_COS1],
                             p[G_CRANK_SIN1], p[G_CRANK_S1], p[G_CRANK_X1])
    length = p[G_ROD_HOME] + (x3 - p[G_X3_HOME])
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
                       p[G_INV_P_AMB], p[k + K_C_RHO],
                       p[k + K_C_LEAK], p[k + K_DEAD], p[k + K_INV_1MD], p[k + K_B],
                       p[k + K_INV_1MB], p[k + K_R_LAM], p[k + K_LAM_C1], p[k + K_LAM_C2])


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
        o = CYL0 + NCYL_PAR * i
        x = state[i, X]
        v = state[i, V]
        z = state[i, Z]
        p_a = state[i, P_A]
        p_b = state[i, P_B]
        area_a = p[o + C_AREA_A]
        area_b = p[o + C_AREA_B]
        stroke = p[o + C_STROKE]
        dspool = (0.0, 0.0)
        dvspool = (0.0, 0.0)
        mdot = (0.0, 0.0)
        for ch in range(2):
            kv = VALVE0 + NVALVE_PAR * (2 * i + ch)
            spool = state[i, SPOOL_A + ch]
            u = min(1.0, max(-1.0, u6[2 * i + ch]))
            if p[kv + K_SPOOL_ORDER2] != 0.0:
                w = state[i, SPOOL_VA + ch]
                vmax = p[kv + K_SPOOL_VMAX]
                demand = min(vmax, max(-vmax, p[kv + K_SPOOL_KPOS] * (u - spool)))
                ds = w
                dw = p[kv + K_SPOOL_RATE] * (demand - w)
            else:
                ds = (u - spool) * p[kv + K_INV_TAU]
                dw = 0.0
            md = _valve_flow(spool, p_a if ch == 0 else p_b, p_supply, p_amb, inv_p_supply,
                             inv_p_amb,
                             p[kv + K_C_RHO], p[kv + K_C_LEAK], p[kv + K_DEAD],
                             p[kv + K_INV_1MD], p[kv + K_B], p[kv + K_INV_1MB],
                             p[kv + K_R_LAM], p[kv + K_LAM_C1], p[kv + K_LAM_C2])
            if ch == 0:
                dspool = (ds, dspool[1])
                dvspool = (dw, dvspool[1])
                mdot = (md, mdot[1])
            else:
                dspool = (dspool[0], ds)
                dvspool = (dvspool[0], dw)
                mdot = (mdot[0], md)

        if p[o + C_CLAMPED] != 0.0:
            v = 0.0
            zdot = 0.0
            acc = 0.0
        else:
            sigma0 = p[o + C_SIGMA0]
            g = p[o + C_F_COULOMB] + p[o + C_F_STRIBECK] * math.exp(-v * v * p[o + C_INV_VS2])
            zdot = v - sigma0 * abs(v) * z / g
            f_fric = sigma0 * z + p[o + C_SIGMA1] * zdot + p[o + C_SIGMA2] * v
            f_stop = 0.0
            if x < 0.0:
                depth = -x
                f_stop = min(0.0, -p[o + C_K_STOP] * depth
                             + p[o + C_D_STOP] * v * min(1.0, depth / STOP_DAMPING_RAMP_M))
            elif x > stroke:
                depth = x - stroke
                f_stop = max(0.0, p[o + C_K_STOP] * depth
                             + p[o + C_D_STOP] * v * min(1.0, depth / STOP_DAMPING_RAMP_M))
            acc = (area_a * p_a - area_b * p_b - p[o + C_AMB_FORCE]
                   - f_fric - f_load - f_stop) * p[o + C_INV_MASS]

        vol_a = p[o + C_VA0] + area_a * x
        vol_b = p[o + C_VB0] + area_b * (stroke - x)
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
        o = CYL0 + NCYL_PAR * i
        if p[o + C_CLAMPED] == 0.0:
            r = p[o + C_SIGMA0] * abs(state[i, V]) / max(p[o + C_F_COULOMB], 1e-3)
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
            stroke = p[CYL0 + NCYL_PAR * i + C_STROKE]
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
    ca, sa, _ = crank_angle(state[0, X], p[G_CRANK_A0], p[G_CRANK_R0], p[G_CRANK_COS0],
                            p[G_CRANK_SIN0], p[G_CRANK_S0], p[G_CRANK_X0])
    cb, sb, _ = crank_angle(state[1, X], p[G_CRANK_A1], p[G_CRANK_R1], p[G_CRANK_COS1],
                            p[G_CRANK_SIN1], p[G_CRANK_S1], p[G_CRANK_X1])
    out[0] = _quantise(math.atan2(sa, ca), q)
    out[1] = _quantise(math.atan2(sb, cb), q)
    out[2] = _quantise(state[2, X] + p[G_POS_NOISE] * noise[0], p[G_POS_RES])
    for i in range(N_CYLINDERS):
        out[3 + 2 * i] = _quantise(state[i, P_A] + p[G_P_NOISE] * noise[1 + 2 * i], p[G_P_RES])
        out[4 + 2 * i] = _quantise(state[i, P_B] + p[G_P_NOISE] * noise[2 + 2 * i], p[G_P_RES])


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
