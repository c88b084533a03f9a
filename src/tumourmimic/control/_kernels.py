r"""Compiled kernels of the controllers: array layouts, valve map, loops, step functions.

Everything the compiled controller step touches lives in this module, except the
slider-crank kinematics shared with the twin and the supervisor
(:mod:`tumourmimic.rig._kinematics_kernels`) and the port layout
(:mod:`tumourmimic.rig.ports`); :func:`tumourmimic._kernel_cache.guard_kernel_cache` drops
the cached kernels when one of those changes. The equations are documented where the
Python side of each part lives:

- valve map lookup and inverse: :mod:`tumourmimic.control.valve_map`;
- force allocation: :mod:`tumourmimic.control.force_allocation`;
- observer: :mod:`tumourmimic.control.observer`;
- position law, friction feed-forward, anti-windup: :mod:`tumourmimic.control.position_loop`;
- pressure loop: :mod:`tumourmimic.control.pressure_loop`;
- the cascaded step: :mod:`tumourmimic.control.cascaded`; the PID: :mod:`tumourmimic.control.pid`.

Layouts (named once, here, with :class:`tumourmimic._layout.Slots`)
--------------------------------------------------------------------
Cascaded ``param_vector``: top-level entries ``CP_*``, the nominal mechanism at
``CP_KIN`` (``KN_*``), per cylinder a block of ``N_CC`` at ``CP_CYL + N_CC i``
(``CC_*``), per valve ``N_CV`` at ``CP_VALVE + N_CV k`` (``CV_*``). Cascaded ``state``:
``CT_COUNT``, then per cylinder ``N_CS`` at ``CT_CYL + N_CS i`` (``CS_*``). PID
``param_vector``: ``PP_*``, the mechanism at ``PP_KIN``, per cylinder ``PC_*`` at
``PP_CYL + N_PC i``; PID ``state``: ``PS_*`` at ``N_PS i``. Diagnostics (both
controllers, shape ``(N_DIAG,)``): ``D_*``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from tumourmimic._kernel_cache import guard_kernel_cache
from tumourmimic._layout import Slots
from tumourmimic.rig import _kinematics_kernels, ports
from tumourmimic.rig import params as rig_params
from tumourmimic.rig._kinematics_kernels import KN_CRANK, N_CR, N_KN, crank_position
from tumourmimic.rig.params import N_CYLINDERS
from tumourmimic.rig.ports import SENSOR_PRESSURE0, SENSOR_X3

N_CYL = N_CYLINDERS

# ====================================================================== shared layouts

# Diagnostics vector (both controllers)
_d = Slots("D_")
D_F_U = _d(3)        # N, estimated lumped disturbance F_U (incl. friction feed-forward)
D_P_D = _d(6)        # Pa, desired pressures, valve order (PID: the measured ones)
D_FORCE_D = _d(3)    # N, desired piston force
D_X_HAT = _d(3)      # m, position estimate (PID: measured)
D_V_HAT = _d(3)      # m/s, velocity estimate (PID: filtered difference)
D_SAT = _d(3)        # force allocation (PID: output) saturation flag
N_DIAG = _d.size

# ====================================================================== cascaded layout
# per cylinder
_cc = Slots("CC_")
CC_MASS = _cc()          # kg, nominal reduced mass
CC_INV_MASS = _cc()      # 1/kg
CC_AREA_A = _cc()        # m^2
CC_AREA_B = _cc()        # m^2
CC_VA0 = _cc()           # m^3, nominal dead volume A
CC_VB0 = _cc()           # m^3, nominal dead volume B
CC_STROKE = _cc()        # m
CC_AMB_FORCE = _cc()     # N, p_0 (A_A - A_B)
CC_K0 = _cc()            # 1/s^2
CC_K1 = _cc()            # 1/s
CC_KI = _cc()            # 1/s^3
CC_INT_LIMIT = _cc()     # m s, clamp of the error integral
CC_LEVEL_SUM = _cc()     # N, S = A_A p_A + A_B p_B of the level condition
CC_LX = _cc()            # 1, observer gains
CC_LV = _cc()            # 1/s
CC_LF = _cc()            # N/m
CC_FRIC_FF = _cc()       # N, kappa F_C: Coulomb part of the friction feed-forward
CC_FRIC_STRIBECK = _cc()  # N, kappa (F_S - F_C): Stribeck part
CC_FRIC_VISC = _cc()     # N s/m, kappa sigma_2: viscous part
CC_INV_VS2 = _cc()       # s^2/m^2, 1 / v_s^2 (nominal Stribeck velocity)
CC_QUANTISED = _cc()     # 1: cell Kalman filter on the encoder reading (cylinders 1, 2)
CC_KF_QV = _cc()         # (m/s)^2, its process noise per sample on v (T^2 s_F^2/m^2)
CC_KF_QF = _cc()         # N^2, its process noise per sample on F_U (random walk s_U^2 T)
CC_KF_R0 = _cc()         # m^2, variance floor of the edge-crossing measurement
CC_KF_CELL_VAR = _cc()   # m^2, q^2/12 of the cell at the home pose (bound of P_xx)
CC_KF_P0F = _cc()        # N^2, initial variance of F_U
CC_KF_BOUND = _cc()      # 1, beta^2: P_xx is kept below (beta q)^2, q the cell's width
CC_LG_ON = _cc()         # 1: the observer carries the nominal LuGre model, 0: F_U only
CC_LG_SIGMA0 = _cc()     # N/m, kappa x nominal bristle stiffness sigma_0
CC_LG_SIGMA1 = _cc()     # N s/m, kappa x nominal bristle damping sigma_1
CC_LG_SIGMA2 = _cc()     # N s/m, kappa x nominal viscous coefficient sigma_2
CC_LG_FC = _cc()         # N, kappa x nominal Coulomb force F_C
CC_LG_FSC = _cc()        # N, nominal F_S - F_C (Stribeck part; uses CC_INV_VS2)
N_CC = _cc.size

# per valve
_cv = Slots("CV_")
CV_SPOOL_A = _cv()       # 1, exp(-T / tau_spool), nominal spool model
CV_SPOOL_GAIN = _cv()    # 1, spool gain g of the pressure loop
CV_KP = _cv()            # 1/s, pressure gain k_p of the pressure loop
N_CV = _cv.size

# the parameter vector
_cp = Slots("CP_")
CP_DT = _cp()            # s, control sample time T
CP_DT_OUTER = _cp()      # s, outer sample time D T
CP_DIVIDER = _cp()       # 1, D (control samples per outer sample)
CP_P_AMB = _cp()         # Pa, p_0
CP_N_POLY = _cp()        # 1, polytropic exponent n
CP_RT = _cp()            # J/kg, R T
CP_P_LO = _cp()          # Pa, lower bound of desired pressures
CP_P_HI = _cp()          # Pa, upper bound
CP_FORCE_FILTER = _cp()  # 1, first-order filter coefficient of the measured force (1: off)
CP_FRIC_VEL = _cp()      # m/s, velocity scale of the friction feed-forward tanh(x_d' / v_f)
CP_FAST_DOB = _cp()      # 1: the disturbance estimate enters the force at the control rate
CP_PF_GAIN = _cp()       # 1, correction gain L_p of the pressure observer (1: measured)
CP_DZ_FRACTION = _cp()   # 1, linear band of the valve inverse, fraction eps of the full flow
CP_ENC_QUANTUM = _cp()   # rad, nominal encoder quantum 2 pi / counts per rev
CP_FRIC_PREDICT = _cp()  # s, horizon tau of the friction prediction of the LuGre observer
CP_KIN = _cp(N_KN)       # the nominal mechanism (KN_* of rig._kinematics_kernels)
CP_CYL = _cp(N_CC * N_CYL)          # cylinder i at CP_CYL + N_CC i (CC_*)
CP_VALVE = _cp(N_CV * 2 * N_CYL)    # valve k at CP_VALVE + N_CV k (CV_*)
NPARAM = _cp.size

# state, per cylinder
_cs = Slots("CS_")
CS_X_HAT = _cs()         # m
CS_V_HAT = _cs()         # m/s
CS_F_HAT = _cs()         # N, estimated residual disturbance (F_U minus the feed-forward)
CS_INTEGRAL = _cs()      # m s, integral of (x_hat - x_d)
CS_FORCE_D = _cs()       # N
CS_PA_D = _cs()          # Pa, desired pressures at the last outer sample
CS_PB_D = _cs()
CS_DPA_D = _cs()         # Pa/s, their rates
CS_DPB_D = _cs()
CS_SAT = _cs()           # force allocation saturation flag of the last outer sample
CS_FORCE_PREV = _cs()    # N, (filtered) measured force of the previous sample
CS_SPOOL_A_HAT = _cs()   # 1, spool model of valve A
CS_SPOOL_B_HAT = _cs()   # 1, spool model of valve B
CS_F_FF = _cs()          # N, friction feed-forward of the last outer sample
CS_FORCE_RATE_D = _cs()  # N/s, desired force rate of the last outer sample
CS_F_HAT_TICK = _cs()    # N, CS_F_HAT at the last outer sample
CS_PA_PRED = _cs()       # Pa, pressure observer: prediction of p_A for the next sample
CS_PB_PRED = _cs()       # Pa, the same for p_B
CS_THETA_PREV = _cs()    # rad, previous encoder reading (cell Kalman filter)
CS_P_XX = _cs()          # its covariance of (x, v, F_U): m^2
CS_P_XV = _cs()          # m^2/s
CS_P_XF = _cs()          # m N
CS_P_VV = _cs()          # m^2/s^2
CS_P_VF = _cs()          # m N/s
CS_P_FF = _cs()          # N^2
CS_Z_HAT = _cs()         # m, LuGre observer: bristle deflection estimate
CS_F_FRIC = _cs()        # N, LuGre observer: friction estimate used by the position law
N_CS = _cs.size

# the state vector
_ct = Slots("CT_")
CT_COUNT = _ct()                # control samples since the last outer sample
CT_CYL = _ct(N_CS * N_CYL)      # cylinder i at CT_CYL + N_CS i (CS_*)
NSTATE = _ct.size

# ====================================================================== PID layout
# per cylinder
_pc = Slots("PC_")
PC_KP = _pc()            # 1/m
PC_KI = _pc()            # 1/(m s)
PC_KD = _pc()            # s/m
PC_KV = _pc()            # s/m
PC_DEADBAND = _pc()      # 1
PC_INT_LIMIT = _pc()     # m s, clamp of the error integral
N_PC = _pc.size

# the parameter vector
_pp = Slots("PP_")
PP_DT = _pp()            # s
PP_D_FILTER = _pp()      # 1, filter coefficient 1 - exp(-T / T_D)
PP_DB_WIDTH = _pp()      # 1, width w of the dead-band compensation's linear band (0: step)
PP_KIN = _pp(N_KN)       # the nominal mechanism
PP_CYL = _pp(N_PC * N_CYL)      # cylinder i at PP_CYL + N_PC i (PC_*)
PID_NPARAM = _pp.size

# state, per cylinder (cylinder i at N_PS i)
_ps = Slots("PS_")
PS_INTEGRAL = _ps()      # m s
PS_Y_PREV = _ps()        # m, previous measured position
PS_DY_FILT = _ps()       # m/s, filtered measured velocity
PS_U_PREV = _ps()        # 1, last output (for the anti-windup)
N_PS = _ps.size
PID_NSTATE = N_PS * N_CYL

# ====================================================================== small kernels


# The controller's kernels allocate nothing: compiled without the numba runtime
# (_nrt=False), calls between them pass arrays without atomic reference counting (the
# largest cost of a step otherwise); a kernel that allocated would not compile.
_noalloc = nb.njit(cache=True, _nrt=False)
_noalloc_inline = nb.njit(cache=True, inline="always", _nrt=False)


# Packed valve map (tumourmimic.control.valve_map.ValveMap.packed): a header, then the
# input grid, the pressure grid and the flows of the six valves, each (N_p, N_u) row-major.
_vt = Slots("VT_")
VT_NU = _vt()            # N_u, points of the input grid
VT_NP = _vt()            # N_p, points of the pressure grid
N_VT = _vt.size          # the input grid starts here


@_noalloc_inline
def _table_rows(table: np.ndarray, valve: int) -> tuple[int, int, int]:
    # N_u, N_p and the start of the valve's flow rows in the packed map.
    nu = int(table[VT_NU])
    npr = int(table[VT_NP])
    return nu, npr, N_VT + nu + npr + valve * npr * nu


@_noalloc_inline
def _pressure_cell(table: np.ndarray, p: float) -> tuple[int, float]:
    # Row j and weight w with p = (1-w) p_j + w p_{j+1} on the uniform pressure grid.
    nu = int(table[VT_NU])
    npr = int(table[VT_NP])
    p0 = table[N_VT + nu]
    dp = table[N_VT + nu + 1] - p0
    s = (p - p0) / dp
    if s <= 0.0:
        return 0, 0.0
    if s >= npr - 1:
        return npr - 2, 1.0
    j = int(s)
    if j > npr - 2:
        j = npr - 2
    return j, s - j


@_noalloc
def valve_flow(table: np.ndarray, valve: int, u: float, p: float) -> float:
    """Mass flow ``f_k(u, p)``, kg/s, bilinear on the packed table (inputs clamped)."""
    nu, _, fo = _table_rows(table, valve)
    ug = N_VT
    j, w = _pressure_cell(table, p)
    if u <= table[ug]:
        i = 0
        a = 0.0
    elif u >= table[ug + nu - 1]:
        i = nu - 2
        a = 1.0
    else:
        lo = 0
        hi = nu - 1
        while hi - lo > 1:
            mid = (lo + hi) >> 1
            if table[ug + mid] <= u:
                lo = mid
            else:
                hi = mid
        i = lo
        a = (u - table[ug + i]) / (table[ug + i + 1] - table[ug + i])
    r0 = fo + j * nu + i
    r1 = r0 + nu
    f_lo = (1.0 - w) * table[r0] + w * table[r1]
    f_hi = (1.0 - w) * table[r0 + 1] + w * table[r1 + 1]
    return f_lo + a * (f_hi - f_lo)


@_noalloc
def valve_inverse(table: np.ndarray, valve: int, mdot: float, p: float) -> float:
    """Valve input ``u = f_k^-1(m'_d, p)`` on the packed table; saturates at the grid ends."""
    nu, _, fo = _table_rows(table, valve)
    ug = N_VT
    j, w = _pressure_cell(table, p)
    r0 = fo + j * nu
    r1 = r0 + nu
    w0 = 1.0 - w
    f_first = w0 * table[r0] + w * table[r1]
    if mdot <= f_first:
        return table[ug]
    f_last = w0 * table[r0 + nu - 1] + w * table[r1 + nu - 1]
    if mdot >= f_last:
        return table[ug + nu - 1]
    lo = 0
    hi = nu - 1
    f_lo = f_first
    f_hi = f_last
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        f_mid = w0 * table[r0 + mid] + w * table[r1 + mid]
        if f_mid <= mdot:
            lo = mid
            f_lo = f_mid
        else:
            hi = mid
            f_hi = f_mid
    a = (mdot - f_lo) / (f_hi - f_lo)
    return table[ug + lo] + a * (table[ug + hi] - table[ug + lo])


@_noalloc
def valve_flow_many(table: np.ndarray, valve: int, u: np.ndarray, p: np.ndarray,
                    out: np.ndarray) -> None:
    """:func:`valve_flow` elementwise over 1-D arrays."""
    for n in range(u.size):
        out[n] = valve_flow(table, valve, u[n], p[n])


@_noalloc
def valve_inverse_many(table: np.ndarray, valve: int, mdot: np.ndarray, p: np.ndarray,
                       out: np.ndarray) -> None:
    """:func:`valve_inverse` elementwise over 1-D arrays."""
    for n in range(mdot.size):
        out[n] = valve_inverse(table, valve, mdot[n], p[n])


@_noalloc
def allocate(force_n: float, force_rate_n_s: float, area_a: float, area_b: float,
             p_ambient: float, level_sum: float, p_lo: float, p_hi: float
             ) -> tuple[float, float, float, float, int]:
    """Desired pressures ``(p_A, p_B)`` Pa, their rates Pa/s and the saturation flag."""
    f = force_n + p_ambient * (area_a - area_b)
    df = force_rate_n_s
    f_max = area_a * p_hi - area_b * p_lo
    f_min = area_a * p_lo - area_b * p_hi
    if f >= f_max:
        return p_hi, p_lo, 0.0, 0.0, 1
    if f <= f_min:
        return p_lo, p_hi, 0.0, 0.0, -1
    p_a = (level_sum + f) / (2.0 * area_a)
    dp_a = df / (2.0 * area_a)
    dp_b = -df / (2.0 * area_b)
    # Interval of p_A for which p_B = (A_A p_A - F') / A_B stays inside [p_lo, p_hi].
    a_lo = max(p_lo, (f + area_b * p_lo) / area_a)
    a_hi = min(p_hi, (f + area_b * p_hi) / area_a)
    if p_a < a_lo or p_a > a_hi:
        low = p_a < a_lo
        p_a = a_lo if low else a_hi
        # Clamped, one chamber sits at its pressure limit and the other carries the whole
        # force rate: p_B when p_A is the pinned one, p_A when p_B is.
        if p_a == (p_lo if low else p_hi):
            dp_a = 0.0
            dp_b = -df / area_b
        else:
            dp_a = df / area_a
            dp_b = 0.0
    return p_a, (area_a * p_a - f) / area_b, dp_a, dp_b, 0


@_noalloc_inline
def _observer_predict(est: np.ndarray, j: int, force_prev: float, dt: float,
                      inv_mass: float) -> tuple[float, float, float]:
    """Model step ``Phi xi + Gamma dF`` of ``(x, v, F_U)`` at ``est[j:j+3]``, force held."""
    x = est[j]
    v = est[j + 1]
    f_u = est[j + 2]
    acc = (force_prev - f_u) * inv_mass
    return x + dt * v + 0.5 * dt * dt * acc, v + dt * acc, f_u


@_noalloc
def observer_update(est: np.ndarray, j: int, y: float, force_prev: float, dt: float,
                    inv_mass: float, l_x: float, l_v: float, l_f: float) -> None:
    """One predict-correct step of the current estimator of ``(x, v, F_U)`` at ``est[j:]``."""
    x_bar, v_bar, f_u = _observer_predict(est, j, force_prev, dt, inv_mass)
    innov = y - x_bar
    est[j] = x_bar + l_x * innov
    est[j + 1] = v_bar + l_v * innov
    est[j + 2] = f_u + l_f * innov


@_noalloc
def lugre_rate(v: float, params: np.ndarray, o: int) -> float:
    """Bristle rate ``a = sigma_0 |v| / g(v)`` (1/s) of the nominal LuGre model at ``o``.

    ``g(v) = F_C + (F_S - F_C) exp(-v^2 / v_s^2)``.
    """
    g = params[o + CC_LG_FC] + params[o + CC_LG_FSC] * math.exp(-v * v * params[o + CC_INV_VS2])
    return params[o + CC_LG_SIGMA0] * abs(v) / g


@_noalloc
def lugre_force(v: float, z: float, params: np.ndarray, o: int) -> float:
    """Nominal LuGre friction (N) at velocity ``v`` (m/s) and bristle deflection ``z`` (m).

    ``F = sigma_0 z + sigma_1 (v - a z) + sigma_2 v``, ``a`` of :func:`lugre_rate`.
    """
    zdot = v - lugre_rate(v, params, o) * z
    return (params[o + CC_LG_SIGMA0] * z + params[o + CC_LG_SIGMA1] * zdot
            + params[o + CC_LG_SIGMA2] * v)


@_noalloc
def lugre_bristle_step(z: float, v: float, h: float, params: np.ndarray, o: int) -> float:
    """Exact bristle update over ``h`` (s) at a held velocity ``v``, m.

    ``z(h) = z e^{-a h} + v h (1 - e^{-a h}) / (a h)`` (``a`` of :func:`lugre_rate`; the
    limit ``z + v h`` for ``a h -> 0``).
    """
    ah = lugre_rate(v, params, o) * h
    if ah < 1e-9:
        return z + v * h
    e = math.exp(-ah)
    return z * e + v * h * (-math.expm1(-ah)) / ah


@_noalloc
def _lugre_predict_sample(x: float, v: float, z: float, f_u: float, force: float, dt: float,
                          inv_mass: float, a: float, s0: float, s1: float, s2: float
                          ) -> tuple[float, float, float]:
    # Exact solution over dt of (x, v, z) with the bristle rate a frozen (observer module).
    # (v, z)' = M (v, z) + (u, 0), u = (F - F_U) / m, M = [[-c, -k], [1, -a]]
    c = (s1 + s2) * inv_mass
    kk = (s0 - s1 * a) * inv_mass
    u = (force - f_u) * inv_mass
    det = c * a + kk                      # = (s0 + s2 a) / m > 0
    mu = -0.5 * (c + a)
    disc = mu * mu - det
    if disc > 0.0:
        q = math.sqrt(disc)
        ch = math.cosh(q * dt)
        sh = math.sinh(q * dt) / q
    elif disc < 0.0:
        w = math.sqrt(-disc)
        ch = math.cos(w * dt)
        sh = math.sin(w * dt) / w
    else:
        ch = 1.0
        sh = dt
    em = math.exp(mu * dt)
    d0 = em * (ch - mu * sh)              # E = e^{M dt} = d0 I + d1 M
    d1 = em * sh
    e00 = d0 - d1 * c
    e01 = -d1 * kk
    e10 = d1
    e11 = d0 - d1 * a
    # M^-1 = [[-a, k], [-1, -c]] / det; G = M^-1 (E - I); H = M^-1 (G - dt I)
    g00 = (-a * (e00 - 1.0) + kk * e10) / det
    g01 = (-a * e01 + kk * (e11 - 1.0)) / det
    g10 = (-(e00 - 1.0) - c * e10) / det
    h00 = (-a * (g00 - dt) + kk * g10) / det
    v_bar = e00 * v + e01 * z + g00 * u
    z_bar = e10 * v + e11 * z + g10 * u
    x_bar = x + g00 * v + g01 * z + h00 * u
    return v_bar, z_bar, x_bar


@_noalloc
def lugre_observer_update(est: np.ndarray, j: int, jz: int, y: float, force_prev: float,
                          dt: float, inv_mass: float, l_x: float, l_v: float, l_f: float,
                          params: np.ndarray, o: int) -> float:
    """Predict-correct step of the observer with the nominal LuGre model; friction, N.

    ``(x, v, F_U)`` at ``est[j:j+3]``, the bristle deflection ``z`` at ``est[jz]``.
    Prediction: the exact solution over ``dt`` of the linear system of ``(x, v, z)`` with
    the bristle rate ``a`` frozen (two passes: at ``v``, then at the sample's mean
    velocity) and the force
    ``force_prev - F_U`` held (:mod:`tumourmimic.control.observer`); correction of
    ``x, v, F_U`` with the gains, ``z`` follows the corrected velocity through the model.
    Returns the friction estimate ``F_fric(v_hat, z_hat)`` after the correction.
    """
    x = est[j]
    v = est[j + 1]
    f_u = est[j + 2]
    z = est[jz]
    s0 = params[o + CC_LG_SIGMA0]
    s1 = params[o + CC_LG_SIGMA1]
    s2 = params[o + CC_LG_SIGMA2]
    v_bar, z_bar, x_bar = _lugre_predict_sample(x, v, z, f_u, force_prev, dt, inv_mass,
                                                lugre_rate(v, params, o), s0, s1, s2)
    # second pass: the bristle rate at the mean velocity of the sample
    a_mid = lugre_rate(0.5 * (v + v_bar), params, o)
    v_bar, z_bar, x_bar = _lugre_predict_sample(x, v, z, f_u, force_prev, dt, inv_mass,
                                                a_mid, s0, s1, s2)
    innov = y - x_bar
    x_new = x_bar + l_x * innov
    v_new = v_bar + l_v * innov
    est[j] = x_new
    est[j + 1] = v_new
    est[j + 2] = f_u + l_f * innov
    est[jz] = z_bar
    return lugre_force(v_new, z_bar, params, o)


@_noalloc
def lugre_predict(v_hat: float, z_hat: float, acc: float, tau: float, params: np.ndarray,
                  o: int) -> float:
    """Nominal LuGre friction predicted ``tau`` (s) ahead, N.

    The velocity moves on with the reference acceleration ``acc`` (m/s^2),
    ``v_p = v_hat + tau acc``; the bristle deflection follows it over ``tau`` at the mean
    velocity, ``z_p`` = :func:`lugre_bristle_step` ``(z_hat, (v_hat + v_p)/2, tau)``;
    the result is ``F_fric(v_p, z_p)``.
    """
    v_p = v_hat + tau * acc
    z_p = lugre_bristle_step(z_hat, 0.5 * (v_hat + v_p), tau, params, o)
    return lugre_force(v_p, z_p, params, o)


@_noalloc_inline
def _kalman_correct(est: np.ndarray, j: int, c: int, innov: float, r: float) -> None:
    # Measurement update with H = (1, 0, 0), variance r: xi += K innov, P -= K H P.
    pxx = est[c]
    pxv = est[c + 1]
    pxf = est[c + 2]
    s = pxx + r
    kx = pxx / s
    kv = pxv / s
    kf = pxf / s
    est[j] += kx * innov
    est[j + 1] += kv * innov
    est[j + 2] += kf * innov
    est[c] = pxx - kx * pxx
    est[c + 1] = pxv - kx * pxv
    est[c + 2] = pxf - kx * pxf
    est[c + 3] -= kv * pxv
    est[c + 4] -= kv * pxf
    est[c + 5] -= kf * pxf


@_noalloc
def cell_kalman_update(est: np.ndarray, j: int, c: int, theta: float, theta_prev: float,
                       params: np.ndarray, crank: int, quantum: float, force_prev: float,
                       dt: float, inv_mass: float, o: int) -> None:
    """One step of the cell Kalman filter of ``(x, v, F_U)`` at ``est[j:j+3]``.

    Covariance ``(P_xx, P_xv, P_xf, P_vv, P_vf, P_ff)`` at ``est[c:c+6]``; ``theta`` and
    ``theta_prev`` this and the previous encoder reading (rad, whole counts of
    ``quantum``), ``crank`` the slider-crank block, ``o`` the cylinder's parameter block
    (``C_KF_*``). Equations: :mod:`tumourmimic.control.observer`.
    """
    # prediction of the state and its covariance: Phi P Phi^T + diag(0, q_v, q_F)
    x_bar, v_bar, _ = _observer_predict(est, j, force_prev, dt, inv_mass)
    est[j] = x_bar
    est[j + 1] = v_bar
    b = 0.5 * dt * dt * inv_mass
    g = dt * inv_mass
    pxx = est[c]
    pxv = est[c + 1]
    pxf = est[c + 2]
    pvv = est[c + 3]
    pvf = est[c + 4]
    pff = est[c + 5]
    a01 = pxv + dt * pvv - b * pvf
    a02 = pxf + dt * pvf - b * pff
    a12 = pvf - g * pff
    est[c] = (pxx + dt * pxv - b * pxf) + dt * a01 - b * a02
    est[c + 1] = a01 - g * a02
    est[c + 2] = a02
    est[c + 3] = (pvv - g * pvf) - g * a12 + params[o + CC_KF_QV]
    est[c + 4] = a12
    est[c + 5] = pff + params[o + CC_KF_QF]
    half = 0.5 * quantum
    e_minus = crank_position(params, crank, theta - half)
    e_plus = crank_position(params, crank, theta + half)
    lo = min(e_minus, e_plus)
    hi = max(e_minus, e_plus)
    if theta != theta_prev:
        # Count change: the true position crossed the edge of the new cell on the side of
        # the old reading within the last sample, on average half a sample ago.
        x_edge = e_minus if theta > theta_prev else e_plus
        into = 1.0 if crank_position(params, crank, theta) > x_edge else -1.0
        step = max(0.0, into * v_bar) * dt
        z = min(hi, max(lo, x_edge + into * 0.5 * step))
        _kalman_correct(est, j, c, z - x_bar, params[o + CC_KF_R0] + step * step / 12.0)
    else:
        # No count change: the reading is the same measurement as before, so it corrects
        # nothing; only a P_xx grown beyond (beta q)^2 (a long standstill) is brought back
        # to it by a cell-centre update, which keeps the covariance finite.
        var = params[o + CC_KF_BOUND] * (hi - lo) * (hi - lo)
        pxx = est[c]
        if pxx > var * 1.000001:
            _kalman_correct(est, j, c, 0.5 * (lo + hi) - est[j], pxx * var / (pxx - var))
    # Set membership: the position never leaves the cell; a projection moves v and F_U
    # along with it by their regression on x, P_vx / P_xx and P_fx / P_xx.
    xh = est[j]
    d = min(hi, max(lo, xh)) - xh
    if d != 0.0:
        pxx = est[c]
        est[j] = xh + d
        if pxx > 0.0:
            est[j + 1] += est[c + 1] / pxx * d
            est[j + 2] += est[c + 2] / pxx * d


@_noalloc
def position_law(x_hat: float, v_hat: float, f_u_hat: float, ref: np.ndarray, i: int,
                 integral: float, mass: float, k0: float, k1: float, k_i: float
                 ) -> tuple[float, float]:
    """Desired force (N) and its rate (N/s, from the reference jerk) of the flat law."""
    e = x_hat - ref[0, i]
    de = v_hat - ref[1, i]
    force = mass * (ref[2, i] - k1 * de - k0 * e - k_i * integral) + f_u_hat
    return force, mass * ref[3, i]


@_noalloc
def friction_feedforward(v_ref: float, a_ref: float, params: np.ndarray, o: int,
                         v_scale: float) -> tuple[float, float]:
    """Nominal static friction along the reference velocity (N) and its rate (N/s).

    ``F_ff = (F_C + (F_S - F_C) exp(-v^2/v_s^2)) tanh(v/v_f) + sigma_2 v`` (each part
    scaled by kappa in the packed block at ``o``), ``F_ff' = dF_ff/dv * a_ref``.
    """
    f_c = params[o + CC_FRIC_FF]
    if f_c == 0.0:
        return 0.0, 0.0
    f_s = params[o + CC_FRIC_STRIBECK]
    visc = params[o + CC_FRIC_VISC]
    ivs2 = params[o + CC_INV_VS2]
    th = math.tanh(v_ref / v_scale)
    ex = math.exp(-v_ref * v_ref * ivs2)
    g = f_c + f_s * ex
    force = g * th + visc * v_ref
    dg = -2.0 * v_ref * ivs2 * f_s * ex
    dforce = dg * th + g * (1.0 - th * th) / v_scale + visc
    return force, dforce * a_ref


@_noalloc
def integrate_error(integral: float, error: float, dt: float, saturation: int,
                    limit: float) -> float:
    """Anti-windup integration of ``error = x_hat - x_d`` (m); result clamped to ``limit``."""
    if (saturation > 0 and error < 0.0) or (saturation < 0 and error > 0.0):
        return integral
    out = integral + dt * error
    if out > limit:
        return limit
    if out < -limit:
        return -limit
    return out


@_noalloc
def flow_demand(p_d: float, dp_d: float, p: float, volume: float, volume_rate: float,
                k_p: float, n_poly: float, rt: float) -> float:
    """Mass flow (kg/s) of the inverse pressure dynamics for the commanded pressure rate."""
    dp_cmd = dp_d + k_p * (p_d - p)
    return (volume * dp_cmd / n_poly + p * volume_rate) / rt


@_noalloc
def spool_command(s_d: float, s_hat: float, gain: float) -> float:
    """Valve input from the desired spool position with the spool feedback, in [-1, 1]."""
    u = s_hat + gain * (s_d - s_hat)
    if u > 1.0:
        return 1.0
    if u < -1.0:
        return -1.0
    return u


@_noalloc
def valve_inverse_smooth(table: np.ndarray, valve: int, mdot: float, p: float,
                         eps: float) -> float:
    """Valve inverse continuous through zero flow: linear inside the band ``|m'| < m_eps``.

    ``m_eps = eps f(+1, p)`` for ``m' >= 0`` and ``eps |f(-1, p)|`` for ``m' < 0``; inside
    the band ``u = (|m'| / m_eps) f^-1(+-m_eps, p)``, outside it the plain inverse
    (:func:`valve_inverse`). ``eps = 0`` is the plain inverse.
    """
    if eps <= 0.0:
        return valve_inverse(table, valve, mdot, p)
    if mdot >= 0.0:
        m_eps = eps * valve_flow(table, valve, 1.0, p)
    else:
        m_eps = -eps * valve_flow(table, valve, -1.0, p)
    if m_eps <= 0.0 or abs(mdot) >= m_eps:
        return valve_inverse(table, valve, mdot, p)
    edge = valve_inverse(table, valve, m_eps if mdot >= 0.0 else -m_eps, p)
    return abs(mdot) / m_eps * edge


@_noalloc
def pressure_predict(p_hat: float, s_mean: float, table: np.ndarray, valve: int,
                     volume: float, volume_rate: float, dt: float, n_poly: float,
                     rt: float) -> float:
    """One Euler step of the chamber model with the mapped valve flow, Pa.

    ``p_pred = p_hat + T (n / V) (R T f(s, p_hat) - p_hat V')``.
    """
    mdot = valve_flow(table, valve, s_mean, p_hat)
    return p_hat + dt * n_poly / volume * (rt * mdot - p_hat * volume_rate)


@_noalloc
def chamber_command(table: np.ndarray, valve: int, p_d: float, dp_d: float, p: float,
                    volume: float, volume_rate: float, k_p: float, gain: float, s_hat: float,
                    spool_a: float, n_poly: float, rt: float,
                    eps: float = 0.0) -> tuple[float, float]:
    """Inner loop of one chamber: flow demand, inverse map, spool command, spool model.

    ``p`` is the pressure the loop feeds back (measured or observed); ``eps`` the linear
    band of :func:`valve_inverse_smooth`. Returns ``(u, s_hat_next)``.
    """
    mdot = flow_demand(p_d, dp_d, p, volume, volume_rate, k_p, n_poly, rt)
    s_d = valve_inverse_smooth(table, valve, mdot, p, eps)
    u = spool_command(s_d, s_hat, gain)
    return u, spool_a * s_hat + (1.0 - spool_a) * u


# ====================================================================== cascaded step


@_noalloc
def _measured_position(params: np.ndarray, kin: int, sensors: np.ndarray, i: int) -> float:
    if i == 2:
        return sensors[SENSOR_X3]
    return crank_position(params, kin + KN_CRANK + N_CR * i, sensors[i])


@_noalloc
def _measured_force(params: np.ndarray, o: int, p_a: float, p_b: float) -> float:
    return params[o + CC_AREA_A] * p_a - params[o + CC_AREA_B] * p_b - params[o + CC_AMB_FORCE]


@_noalloc
def cascaded_reset(state: np.ndarray, params: np.ndarray, table: np.ndarray,
                   sensors: np.ndarray) -> None:
    """Start the cascaded controller at rest at the measured state (``table`` unused)."""
    state[CT_COUNT] = 0.0
    for i in range(N_CYL):
        o = CP_CYL + N_CC * i
        s = CT_CYL + N_CS * i
        p_a = sensors[SENSOR_PRESSURE0 + 2 * i]
        p_b = sensors[SENSOR_PRESSURE0 + 2 * i + 1]
        force = _measured_force(params, o, p_a, p_b)
        state[s + CS_X_HAT] = _measured_position(params, CP_KIN, sensors, i)
        state[s + CS_V_HAT] = 0.0
        state[s + CS_F_HAT] = force
        state[s + CS_INTEGRAL] = 0.0
        state[s + CS_FORCE_D] = force
        state[s + CS_PA_D] = p_a
        state[s + CS_PB_D] = p_b
        state[s + CS_DPA_D] = 0.0
        state[s + CS_DPB_D] = 0.0
        state[s + CS_SAT] = 0.0
        state[s + CS_FORCE_PREV] = force
        state[s + CS_SPOOL_A_HAT] = 0.0
        state[s + CS_SPOOL_B_HAT] = 0.0
        state[s + CS_F_FF] = 0.0
        state[s + CS_FORCE_RATE_D] = 0.0
        state[s + CS_F_HAT_TICK] = force
        state[s + CS_PA_PRED] = p_a
        state[s + CS_PB_PRED] = p_b
        state[s + CS_THETA_PREV] = sensors[i] if i < 2 else 0.0
        state[s + CS_P_XX] = params[o + CC_KF_CELL_VAR]
        state[s + CS_P_XV] = 0.0
        state[s + CS_P_XF] = 0.0
        state[s + CS_P_VV] = 0.0
        state[s + CS_P_VF] = 0.0
        state[s + CS_P_FF] = params[o + CC_KF_P0F]
        state[s + CS_Z_HAT] = 0.0
        state[s + CS_F_FRIC] = 0.0


@_noalloc
def _chamber(params: np.ndarray, table: np.ndarray, state: np.ndarray, k: int, s_hat: int,
             pred: int, p_d: float, dp_d: float, p_meas: float, volume: float,
             volume_rate: float) -> float:
    # Pressure observer (correct the prediction with the reading), the chamber's loop on
    # the observed pressure, then the prediction for the next sample with the spool's mean
    # position over the sample.
    v = CP_VALVE + N_CV * k
    p_f = state[pred] + params[CP_PF_GAIN] * (p_meas - state[pred])
    s_old = state[s_hat]
    u, s_new = chamber_command(table, k, p_d, dp_d, p_f, volume, volume_rate,
                               params[v + CV_KP], params[v + CV_SPOOL_GAIN], s_old,
                               params[v + CV_SPOOL_A], params[CP_N_POLY], params[CP_RT],
                               params[CP_DZ_FRACTION])
    state[s_hat] = s_new
    state[pred] = pressure_predict(p_f, 0.5 * (s_old + s_new), table, k, volume, volume_rate,
                                   params[CP_DT], params[CP_N_POLY], params[CP_RT])
    return u


@_noalloc
def cascaded_step(state: np.ndarray, params: np.ndarray, table: np.ndarray,
                  sensors: np.ndarray, ref: np.ndarray, u_out: np.ndarray,
                  diag: np.ndarray) -> None:
    """One control sample of the cascaded controller, in place (see
    :mod:`tumourmimic.control.cascaded`).

    ``state`` (NSTATE,), ``params`` (NPARAM,), ``table`` packed valve map, ``sensors``
    (9,), ``ref`` (4, 3) cylinder flag, ``u_out`` (6,), ``diag`` (N_DIAG,).
    """
    dt = params[CP_DT]
    count = state[CT_COUNT]
    outer = count == 0.0
    t_hold = count * dt
    p_lo = params[CP_P_LO]
    p_hi = params[CP_P_HI]
    c_f = params[CP_FORCE_FILTER]
    for i in range(N_CYL):
        o = CP_CYL + N_CC * i
        s = CT_CYL + N_CS * i
        y = _measured_position(params, CP_KIN, sensors, i)
        p_a = sensors[SENSOR_PRESSURE0 + 2 * i]
        p_b = sensors[SENSOR_PRESSURE0 + 2 * i + 1]
        # The observer sees the force minus the known friction feed-forward, so that CS_F_HAT
        # is the residual disturbance (the whole F_U when the feed-forward is off).
        force_obs = state[s + CS_FORCE_PREV] - state[s + CS_F_FF]
        if i < 2 and params[o + CC_QUANTISED] != 0.0:
            cell_kalman_update(state, s + CS_X_HAT, s + CS_P_XX, sensors[i],
                               state[s + CS_THETA_PREV], params, CP_KIN + KN_CRANK + N_CR * i,
                               params[CP_ENC_QUANTUM], force_obs, dt, params[o + CC_INV_MASS], o)
            state[s + CS_THETA_PREV] = sensors[i]
        elif params[o + CC_LG_ON] != 0.0:
            f_fric = lugre_observer_update(state, s + CS_X_HAT, s + CS_Z_HAT, y, force_obs, dt,
                                           params[o + CC_INV_MASS], params[o + CC_LX],
                                           params[o + CC_LV], params[o + CC_LF], params, o)
            tau = params[CP_FRIC_PREDICT]
            if tau > 0.0:
                f_fric = lugre_predict(state[s + CS_V_HAT], state[s + CS_Z_HAT], ref[2, i], tau,
                                       params, o)
            state[s + CS_F_FRIC] = f_fric
        else:
            observer_update(state, s + CS_X_HAT, y, force_obs, dt, params[o + CC_INV_MASS],
                            params[o + CC_LX], params[o + CC_LV], params[o + CC_LF])
        force = _measured_force(params, o, p_a, p_b)
        state[s + CS_FORCE_PREV] += c_f * (force - state[s + CS_FORCE_PREV])
        x_hat = state[s + CS_X_HAT]
        v_hat = state[s + CS_V_HAT]
        # Disturbance compensated by the position law: F_U_hat (+ the LuGre friction
        # estimate when the observer carries the model; CS_F_FRIC stays 0 otherwise).
        f_dist = state[s + CS_F_HAT] + state[s + CS_F_FRIC]
        if outer:
            integral = integrate_error(state[s + CS_INTEGRAL], x_hat - ref[0, i],
                                       params[CP_DT_OUTER], int(state[s + CS_SAT]),
                                       params[o + CC_INT_LIMIT])
            state[s + CS_INTEGRAL] = integral
            f_d, df_d = position_law(x_hat, v_hat, f_dist, ref, i, integral,
                                     params[o + CC_MASS], params[o + CC_K0], params[o + CC_K1],
                                     params[o + CC_KI])
            f_ff, df_ff = friction_feedforward(ref[1, i], ref[2, i], params, o,
                                               params[CP_FRIC_VEL])
            state[s + CS_F_FF] = f_ff
            f_d += f_ff
            df_d += df_ff
            pa0, pb0, dpa, dpb, sat = allocate(
                f_d, df_d, params[o + CC_AREA_A], params[o + CC_AREA_B], params[CP_P_AMB],
                params[o + CC_LEVEL_SUM], p_lo, p_hi)
            state[s + CS_FORCE_D] = f_d
            state[s + CS_FORCE_RATE_D] = df_d
            state[s + CS_F_HAT_TICK] = f_dist
            state[s + CS_PA_D] = pa0
            state[s + CS_PB_D] = pb0
            state[s + CS_DPA_D] = dpa
            state[s + CS_DPB_D] = dpb
            state[s + CS_SAT] = sat
        dpa_d = state[s + CS_DPA_D]
        dpb_d = state[s + CS_DPB_D]
        if params[CP_FAST_DOB] != 0.0 and not outer:
            # Between outer samples the force follows its rate and the observer's latest
            # disturbance estimate (available at the control rate).
            f_now = (state[s + CS_FORCE_D] + t_hold * state[s + CS_FORCE_RATE_D]
                     + f_dist - state[s + CS_F_HAT_TICK])
            pa_d, pb_d, dpa_d, dpb_d, _ = allocate(
                f_now, state[s + CS_FORCE_RATE_D], params[o + CC_AREA_A], params[o + CC_AREA_B],
                params[CP_P_AMB], params[o + CC_LEVEL_SUM], p_lo, p_hi)
        else:
            pa_d = min(p_hi, max(p_lo, state[s + CS_PA_D] + t_hold * state[s + CS_DPA_D]))
            pb_d = min(p_hi, max(p_lo, state[s + CS_PB_D] + t_hold * state[s + CS_DPB_D]))
        stroke = params[o + CC_STROKE]
        x_v = min(stroke, max(0.0, x_hat))
        area_a = params[o + CC_AREA_A]
        area_b = params[o + CC_AREA_B]
        u_out[2 * i] = _chamber(params, table, state, 2 * i, s + CS_SPOOL_A_HAT, s + CS_PA_PRED,
                                pa_d, dpa_d, p_a, params[o + CC_VA0] + area_a * x_v,
                                area_a * v_hat)
        u_out[2 * i + 1] = _chamber(params, table, state, 2 * i + 1, s + CS_SPOOL_B_HAT,
                                    s + CS_PB_PRED, pb_d, dpb_d, p_b,
                                    params[o + CC_VB0] + area_b * (stroke - x_v),
                                    -area_b * v_hat)
        diag[D_F_U + i] = f_dist + state[s + CS_F_FF]
        diag[D_P_D + 2 * i] = pa_d
        diag[D_P_D + 2 * i + 1] = pb_d
        diag[D_FORCE_D + i] = state[s + CS_FORCE_D]
        diag[D_X_HAT + i] = x_hat
        diag[D_V_HAT + i] = v_hat
        diag[D_SAT + i] = state[s + CS_SAT]
    count += 1.0
    state[CT_COUNT] = 0.0 if count >= params[CP_DIVIDER] else count


# ====================================================================== PID step


@_noalloc
def pid_reset(state: np.ndarray, params: np.ndarray, table: np.ndarray,
              sensors: np.ndarray) -> None:
    """Zero integral and velocity, previous position = the measured one (``table`` unused)."""
    for i in range(N_CYL):
        s = N_PS * i
        state[s + PS_INTEGRAL] = 0.0
        state[s + PS_Y_PREV] = _measured_position(params, PP_KIN, sensors, i)
        state[s + PS_DY_FILT] = 0.0
        state[s + PS_U_PREV] = 0.0


@_noalloc
def pid_step(state: np.ndarray, params: np.ndarray, table: np.ndarray, sensors: np.ndarray,
             ref: np.ndarray, u_out: np.ndarray, diag: np.ndarray) -> None:
    """One control sample of the PID baseline, in place (see :mod:`tumourmimic.control.pid`)."""
    dt = params[PP_DT]
    c_d = params[PP_D_FILTER]
    for i in range(N_CYL):
        o = PP_CYL + N_PC * i
        s = N_PS * i
        y = _measured_position(params, PP_KIN, sensors, i)
        dy = (y - state[s + PS_Y_PREV]) / dt
        state[s + PS_Y_PREV] = y
        state[s + PS_DY_FILT] += c_d * (dy - state[s + PS_DY_FILT])
        e = ref[0, i] - y
        u_last = state[s + PS_U_PREV]
        blocked = (u_last >= 1.0 and e > 0.0) or (u_last <= -1.0 and e < 0.0)
        integral = state[s + PS_INTEGRAL]
        if not blocked:
            integral += dt * e
            lim = params[o + PC_INT_LIMIT]
            integral = min(lim, max(-lim, integral))
            state[s + PS_INTEGRAL] = integral
        u = (params[o + PC_KP] * e + params[o + PC_KI] * integral
             + params[o + PC_KD] * (ref[1, i] - state[s + PS_DY_FILT])
             + params[o + PC_KV] * ref[1, i])
        db = params[o + PC_DEADBAND]
        w = params[PP_DB_WIDTH]
        if w > 0.0 and abs(u) < w:
            u += db * u / w
        elif u > 0.0:
            u += db
        elif u < 0.0:
            u -= db
        sat = 0.0
        if u >= 1.0:
            u = 1.0
            sat = 1.0
        elif u <= -1.0:
            u = -1.0
            sat = -1.0
        state[s + PS_U_PREV] = u
        u_out[2 * i] = u
        u_out[2 * i + 1] = -u
        diag[D_F_U + i] = 0.0
        diag[D_FORCE_D + i] = 0.0
        diag[D_P_D + 2 * i] = sensors[SENSOR_PRESSURE0 + 2 * i]
        diag[D_P_D + 2 * i + 1] = sensors[SENSOR_PRESSURE0 + 2 * i + 1]
        diag[D_X_HAT + i] = y
        diag[D_V_HAT + i] = state[s + PS_DY_FILT]
        diag[D_SAT + i] = sat


# ====================================================================== feedforward


@_noalloc
def feedforward_along(params: np.ndarray, table: np.ndarray, ref: np.ndarray,
                      f_load: np.ndarray, force: np.ndarray, p_d: np.ndarray,
                      dp_d: np.ndarray, u: np.ndarray, sat: np.ndarray,
                      s_hat: np.ndarray) -> None:
    """The cascaded law along a reference with the state on it (see
    :mod:`tumourmimic.control.feedforward`), in place.

    ``ref`` (N, 4, 3) cylinder flag, ``f_load`` (N, 3) nominal disturbance, outputs
    ``force`` (N, 3), ``p_d``, ``dp_d``, ``u`` (N, 6), ``sat`` (N, 3); ``s_hat`` (6,) the
    spool models, zero at the start.
    """
    n = ref.shape[0]
    for j in range(n):
        r = ref[j]
        for i in range(N_CYL):
            o = CP_CYL + N_CC * i
            f_d, df_d = position_law(r[0, i], r[1, i], f_load[j, i], r, i, 0.0,
                                     params[o + CC_MASS], params[o + CC_K0],
                                     params[o + CC_K1], params[o + CC_KI])
            f_ff, df_ff = friction_feedforward(r[1, i], r[2, i], params, o,
                                               params[CP_FRIC_VEL])
            f_d += f_ff
            df_d += df_ff
            area_a = params[o + CC_AREA_A]
            area_b = params[o + CC_AREA_B]
            pa, pb, dpa, dpb, s = allocate(f_d, df_d, area_a, area_b, params[CP_P_AMB],
                                           params[o + CC_LEVEL_SUM], params[CP_P_LO],
                                           params[CP_P_HI])
            force[j, i] = f_d
            sat[j, i] = s
            stroke = params[o + CC_STROKE]
            x_v = min(stroke, max(0.0, r[0, i]))
            for ch in range(2):
                kv = 2 * i + ch
                v = CP_VALVE + N_CV * kv
                if ch == 0:
                    p, dp = pa, dpa
                    vol = params[o + CC_VA0] + area_a * x_v
                    vol_rate = area_a * r[1, i]
                else:
                    p, dp = pb, dpb
                    vol = params[o + CC_VB0] + area_b * (stroke - x_v)
                    vol_rate = -area_b * r[1, i]
                uk, s_new = chamber_command(table, kv, p, dp, p, vol, vol_rate,
                                            params[v + CV_KP], params[v + CV_SPOOL_GAIN],
                                            s_hat[kv], params[v + CV_SPOOL_A],
                                            params[CP_N_POLY], params[CP_RT],
                                            params[CP_DZ_FRACTION])
                s_hat[kv] = s_new
                p_d[j, kv] = p
                dp_d[j, kv] = dp
                u[j, kv] = uk


guard_kernel_cache(__name__, _kinematics_kernels, ports, rig_params)
