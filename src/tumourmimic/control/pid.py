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

import numpy as np

from tumourmimic.control._kernels import (
    N_DIAG,
    N_PC,
    PC_DEADBAND,
    PC_INT_LIMIT,
    PC_KD,
    PC_KI,
    PC_KP,
    PC_KV,
    PID_NPARAM,
    PID_NSTATE,
    PP_CYL,
    PP_D_FILTER,
    PP_DB_WIDTH,
    PP_DT,
    PP_KIN,
    pid_reset,
    pid_step,
)
from tumourmimic.control.identification import nominal_valve_map
from tumourmimic.control.parameters import ControllerParams, load_controller_params
from tumourmimic.control.stepping import KernelStepping
from tumourmimic.control.valve_map import ValveMap
from tumourmimic.rig._kinematics_kernels import pack_kinematics
from tumourmimic.rig.params import N_CYLINDERS, RigParams
from tumourmimic.rig.ports import N_VALVE_INPUTS

__all__ = ["PIDController", "pack_pid_params", "pid_reset", "pid_step"]


def pack_pid_params(nominal: RigParams, settings: ControllerParams) -> np.ndarray:
    """The PID kernel's parameter vector (gains in SI from the settings)."""
    pid = settings.pid
    dt = settings.rates.dt_s
    p = np.zeros(PID_NPARAM)
    p[PP_DT] = dt
    tf = pid.derivative_filter_s
    p[PP_D_FILTER] = 1.0 if tf <= 0.0 else 1.0 - math.exp(-dt / tf)
    p[PP_DB_WIDTH] = pid.deadband_width
    pack_kinematics(nominal.geometry, p, PP_KIN)
    for i in range(N_CYLINDERS):
        o = PP_CYL + N_PC * i
        p[o + PC_KP] = pid.kp_per_m[i]
        p[o + PC_KI] = pid.ki_per_m_s[i]
        p[o + PC_KD] = pid.kd_s_per_m[i]
        p[o + PC_KV] = pid.kv_s_per_m[i]
        p[o + PC_DEADBAND] = pid.deadband_compensation[i]
        ki = pid.ki_per_m_s[i]
        p[o + PC_INT_LIMIT] = pid.integral_limit / ki if ki > 0.0 else 0.0
    return p


class PIDController(KernelStepping):
    """The PID baseline, with the interface of the cascaded controller.

    Parameters
    ----------
    nominal : RigParams
        Only the geometry is used (encoder angles -> cylinder positions).
    params : ControllerParams, optional
        Settings (the ``[pid]`` table); the shipped ``controller.toml`` when None.
    valve_map : ValveMap, optional
        The valves as identified on the rig; the datasheet map of ``nominal`` when None.
        The PID law does not use it: the supervisor does (``table``).

    Attributes
    ----------
    kernel, reset_kernel, state, param_vector, table, diag, dt_s
        As for the cascaded controller; ``table`` is the packed valve map, which the PID
        kernel ignores and the safety supervisor's frozen-pressure check models each
        chamber's flow with (:mod:`tumourmimic.control.supervisor`, check 6).
    """

    name = "pid"
    kernel = staticmethod(pid_step)
    reset_kernel = staticmethod(pid_reset)

    def __init__(self, nominal: RigParams, params: ControllerParams | None = None,
                 valve_map: ValveMap | None = None):
        self.nominal = nominal
        self.params = params or load_controller_params()
        self.param_vector = pack_pid_params(nominal, self.params)
        # a whole valve map although the PID law needs none: the supervisor's chamber model
        # reads the controller's table wherever a chamber's valve input points
        self.table = (valve_map or nominal_valve_map(nominal)).packed()
        self.state = np.zeros(PID_NSTATE)
        self.diag = np.zeros(N_DIAG)
        self.dt_s = self.params.rates.dt_s
        self._u = np.zeros(N_VALVE_INPUTS)
