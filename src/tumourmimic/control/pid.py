r"""Baseline: a PID position loop per cylinder driving its two valves antagonistically.

What a user would otherwise pick. Per cylinder, with ``e = x_d - y`` (``y`` the measured
position):

.. math::

    u = k_p e + k_I \textstyle\int e\, dt + k_D \dot e_f + k_v \dot x_d, \qquad
    \dot e_f = \dot x_d - \dot y_f,

where :math:`\dot y_f` is the measured velocity (backward difference) through a first-order
filter of time constant :math:`T_D` (derivative on the measurement, no kick from the
reference). A dead-band compensation adds :math:`d\,\mathrm{sign}(u)` (the valves' dead
zone), then the two valves of the cylinder get

.. math::

    u_A = \mathrm{sat}(u), \qquad u_B = -\mathrm{sat}(u),

so that a positive ``u`` fills chamber A and vents chamber B. Anti-windup: the integral
holds while the output saturates in the direction the error pushes, and
:math:`|k_I \int e|` is clamped to ``integral_limit``.

Same kernel and class interface as :class:`~tumourmimic.control.cascaded.CascadedController`
(``kernel(state, param_vector, table, sensors, ref, u_out, diag)``; ``table`` unused), so
the same closed loop runs either controller. The gains shipped in ``controller.toml`` come
from the search in :mod:`tumourmimic.control.tuning`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from tumourmimic.control.cascaded import (
    D_F_U,
    D_FORCE_D,
    D_P_D,
    D_SAT,
    D_V_HAT,
    D_X_HAT,
    N_DIAG,
)
from tumourmimic.control.parameters import ControllerParams, load_controller_params
from tumourmimic.rig._kinematics_kernels import crank_position
from tumourmimic.rig.kinematics import N_GEOMETRY, geometry_vector
from tumourmimic.rig.params import N_CYLINDERS, RigParams
from tumourmimic.rig.ports import N_SENSORS, N_VALVE_INPUTS, SENSOR_PRESSURE0, SENSOR_X3

# ------------------------------------------------------------------ parameter vector
P_DT = 0             # s
P_D_FILTER = 1       # 1, filter coefficient 1 - exp(-T / T_D)
GEO0 = 2
NGLOBAL_PAR = GEO0 + N_GEOMETRY
(
    C_KP,            # 1/m
    C_KI,            # 1/(m s)
    C_KD,            # s/m
    C_KV,            # s/m
    C_DEADBAND,      # 1
    C_INT_LIMIT,     # m s, clamp of the error integral
) = range(6)
NCYL_PAR = 6
CYL0 = NGLOBAL_PAR
NPARAM = CYL0 + NCYL_PAR * N_CYLINDERS

# ------------------------------------------------------------------ state vector
(
    INTEGRAL,        # m s
    Y_PREV,          # m, previous measured position
    DY_FILT,         # m/s, filtered measured velocity
    U_PREV,          # 1, last output (for the anti-windup)
) = range(4)
NCYL_STATE = 4
NSTATE = NCYL_STATE * N_CYLINDERS


@nb.njit(cache=True)
def _position(params: np.ndarray, sensors: np.ndarray, i: int) -> float:
    if i == 2:
        return sensors[SENSOR_X3]
    return crank_position(params[GEO0:GEO0 + N_GEOMETRY], i, sensors[i])


@nb.njit(cache=True)
def pid_reset(state: np.ndarray, params: np.ndarray, table: np.ndarray,
              sensors: np.ndarray) -> None:
    """Zero integral and velocity, previous position = the measured one."""
    for i in range(N_CYLINDERS):
        s = NCYL_STATE * i
        state[s + INTEGRAL] = 0.0
        state[s + Y_PREV] = _position(params, sensors, i)
        state[s + DY_FILT] = 0.0
        state[s + U_PREV] = 0.0


@nb.njit(cache=True)
def pid_step(state: np.ndarray, params: np.ndarray, table: np.ndarray, sensors: np.ndarray,
             ref: np.ndarray, u_out: np.ndarray, diag: np.ndarray) -> None:
    """One control sample of the PID baseline (module docstring), in place.

    Parameters as :func:`~tumourmimic.control.cascaded.cascaded_step`; ``diag`` gets
    ``D_X_HAT`` (measured positions), ``D_V_HAT`` (filtered velocities), ``D_SAT``
    (output saturation flags), ``D_P_D`` the measured pressures and ``D_F_U`` zeros (the
    PID estimates no disturbance).
    """
    dt = params[P_DT]
    c_d = params[P_D_FILTER]
    for i in range(N_CYLINDERS):
        o = CYL0 + NCYL_PAR * i
        s = NCYL_STATE * i
        y = _position(params, sensors, i)
        dy = (y - state[s + Y_PREV]) / dt
        state[s + Y_PREV] = y
        state[s + DY_FILT] += c_d * (dy - state[s + DY_FILT])
        e = ref[0, i] - y
        u_last = state[s + U_PREV]
        blocked = (u_last >= 1.0 and e > 0.0) or (u_last <= -1.0 and e < 0.0)
        integral = state[s + INTEGRAL]
        if not blocked:
            integral += dt * e
            lim = params[o + C_INT_LIMIT]
            integral = min(lim, max(-lim, integral))
            state[s + INTEGRAL] = integral
        u = (params[o + C_KP] * e + params[o + C_KI] * integral
             + params[o + C_KD] * (ref[1, i] - state[s + DY_FILT]) + params[o + C_KV] * ref[1, i])
        db = params[o + C_DEADBAND]
        if u > 0.0:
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
        state[s + U_PREV] = u
        u_out[2 * i] = u
        u_out[2 * i + 1] = -u
        diag[D_F_U + i] = 0.0
        diag[D_FORCE_D + i] = 0.0
        diag[D_P_D + 2 * i] = sensors[SENSOR_PRESSURE0 + 2 * i]
        diag[D_P_D + 2 * i + 1] = sensors[SENSOR_PRESSURE0 + 2 * i + 1]
        diag[D_X_HAT + i] = y
        diag[D_V_HAT + i] = state[s + DY_FILT]
        diag[D_SAT + i] = sat


def pack_pid_params(nominal: RigParams, settings: ControllerParams) -> np.ndarray:
    """The PID kernel's parameter vector (gains in SI from the settings)."""
    pid = settings.pid
    dt = settings.rates.dt_s
    p = np.zeros(NPARAM)
    p[P_DT] = dt
    tf = pid.derivative_filter_s
    p[P_D_FILTER] = 1.0 if tf <= 0.0 else 1.0 - math.exp(-dt / tf)
    p[GEO0:GEO0 + N_GEOMETRY] = geometry_vector(nominal.geometry)
    for i in range(N_CYLINDERS):
        o = CYL0 + NCYL_PAR * i
        p[o + C_KP] = pid.kp_per_m[i]
        p[o + C_KI] = pid.ki_per_m_s[i]
        p[o + C_KD] = pid.kd_s_per_m[i]
        p[o + C_KV] = pid.kv_s_per_m[i]
        p[o + C_DEADBAND] = pid.deadband_compensation[i]
        ki = pid.ki_per_m_s[i]
        p[o + C_INT_LIMIT] = pid.integral_limit / ki if ki > 0.0 else 0.0
    return p


class PIDController:
    """The PID baseline, with the interface of the cascaded controller.

    Parameters
    ----------
    nominal : RigParams
        Only the geometry is used (encoder angles -> cylinder positions).
    params : ControllerParams, optional
        Settings (the ``[pid]`` table); the shipped ``controller.toml`` when None.

    Attributes
    ----------
    kernel, reset_kernel, state, param_vector, table, diag, dt_s
        As for the cascaded controller; ``table`` is a dummy array.
    """

    name = "pid"
    kernel = staticmethod(pid_step)
    reset_kernel = staticmethod(pid_reset)

    def __init__(self, nominal: RigParams, params: ControllerParams | None = None):
        self.nominal = nominal
        self.params = params or load_controller_params()
        self.param_vector = pack_pid_params(nominal, self.params)
        self.table = np.zeros(1)
        self.state = np.zeros(NSTATE)
        self.diag = np.zeros(N_DIAG)
        self.dt_s = self.params.rates.dt_s
        self._u = np.zeros(N_VALVE_INPUTS)

    def reset(self, sensors: np.ndarray) -> None:
        """Zero integral at the measured position."""
        self.reset_kernel(self.state, self.param_vector, self.table, _sensors(sensors))

    def step(self, sensors: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """One control sample: sensors (9,) and reference flag (4, 3) -> valve inputs (6,)."""
        ref = np.ascontiguousarray(ref, dtype=np.float64)
        if ref.shape != (4, N_CYLINDERS):
            raise ValueError(f"ref must have shape (4, 3), got {ref.shape}")
        self.kernel(self.state, self.param_vector, self.table, _sensors(sensors), ref, self._u,
                    self.diag)
        return self._u.copy()


def _sensors(sensors: np.ndarray) -> np.ndarray:
    s = np.ascontiguousarray(sensors, dtype=np.float64)
    if s.shape != (N_SENSORS,):
        raise ValueError(f"sensors must have shape ({N_SENSORS},), got {s.shape}")
    return s
