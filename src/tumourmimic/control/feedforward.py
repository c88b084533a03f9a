r"""The cascaded controller's feedforward along a reference, for a target that runs it.

Along a desired cylinder flag :math:`(x_d, \dot x_d, \ddot x_d, \dddot x_d)` (per cylinder)
the controller's nominal model gives what the loops would command if the plant were the
nominal rig and the state followed the reference exactly (observer estimates
:math:`\hat x = x_d`, :math:`\hat v = \dot x_d`, integral 0, pressures on their desired
values). The same compiled functions as the controller step compute it
(:mod:`tumourmimic.control._kernels`):

1. the flat position law (:func:`~tumourmimic.control._kernels.position_law`) with the
   nominal disturbance :math:`\hat F_U = F_{load}(x_d)`, the payload's weight mapped onto
   the cylinders, :math:`F_{load} = -J(x_d)^T m_p g\, e_g`
   (:func:`~tumourmimic.rig.kinematics.cylinder_forces_from_end_effector_force`), plus the
   controller's friction feed-forward when its settings switch it on:

   .. math:: \Delta F_d = m \ddot x_d + F_{load} + F_{ff}, \qquad
             \Delta \dot F_d = m \dddot x_d + \dot F_{ff};

2. the force allocation (:func:`~tumourmimic.control._kernels.allocate`): desired
   chamber pressures :math:`p_{A,d}, p_{B,d}` (Pa absolute) and their rates;
3. per chamber the pressure loop (:func:`~tumourmimic.control._kernels.chamber_command`)
   with the pressure equal to the desired one: the inverse chamber dynamics
   :math:`\dot m_d = \frac{V}{nRT}\dot p_d + \frac{p_d \dot V}{RT}`, the inverse of the
   identified valve map and the spool feedback on the controller's spool model, giving
   the feedforward valve input :math:`u_{ff} \in [-1, 1]`.

As in the controller, the rate of the desired force carries the reference jerk only; the
change of the load along the motion, friction and model error are left to the observer,
which a target running the whole cascaded law adds at run time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from tumourmimic.control import _kernels as k
from tumourmimic.control.cascaded import pack_cascaded_params
from tumourmimic.control.parameters import ControllerParams
from tumourmimic.control.valve_map import ValveMap
from tumourmimic.rig import kinematics
from tumourmimic.rig.params import N_CYLINDERS, RigParams


@dataclass(frozen=True)
class Feedforward:
    """Feedforward along a reference, sampled like it.

    Attributes
    ----------
    force_n : (N, 3), N, desired piston force ``Delta F_d`` per cylinder
    p_d_pa : (N, 6), Pa absolute, desired chamber pressures (1A, 1B, 2A, 2B, 3A, 3B)
    dp_d_pa_s : (N, 6), Pa/s, their rates
    u_ff : (N, 6), feedforward valve inputs in [-1, 1]
    saturated : (N, 3), int, force allocation saturation flags (0, +1, -1)
    """

    force_n: np.ndarray
    p_d_pa: np.ndarray
    dp_d_pa_s: np.ndarray
    u_ff: np.ndarray
    saturated: np.ndarray


# Not cached on disk: numba's cache is keyed on this file only, and the kernels it calls
# live in another module (a cached copy could outlive a change there). Compiling takes
# about a second, once per process.
@nb.njit
def _feedforward_loop(params, table, ref, f_load, force, p_d, dp_d, u, sat):  # pragma: no cover
    n = ref.shape[0]
    s_hat = np.zeros(2 * k.N_CYL)
    for j in range(n):
        r = ref[j]
        for i in range(k.N_CYL):
            o = k.CYL0 + k.NCYL_PAR * i
            f_d, df_d = k.position_law(r[0, i], r[1, i], f_load[j, i], r, i, 0.0,
                                       params[o + k.C_MASS], params[o + k.C_K0],
                                       params[o + k.C_K1], params[o + k.C_KI])
            f_ff, df_ff = k.friction_feedforward(r[1, i], r[2, i], params, o,
                                                 params[k.P_FRIC_VEL])
            f_d += f_ff
            df_d += df_ff
            area_a = params[o + k.C_AREA_A]
            area_b = params[o + k.C_AREA_B]
            pa, pb, dpa, dpb, s = k.allocate(f_d, df_d, area_a, area_b, params[k.P_P_AMB],
                                             params[o + k.C_LEVEL_SUM], params[k.P_P_LO],
                                             params[k.P_P_HI])
            force[j, i] = f_d
            sat[j, i] = s
            stroke = params[o + k.C_STROKE]
            x_v = min(stroke, max(0.0, r[0, i]))
            for ch in range(2):
                kv = 2 * i + ch
                v = k.VALVE0 + k.NVALVE_PAR * kv
                if ch == 0:
                    p, dp = pa, dpa
                    vol = params[o + k.C_VA0] + area_a * x_v
                    vol_rate = area_a * r[1, i]
                else:
                    p, dp = pb, dpb
                    vol = params[o + k.C_VB0] + area_b * (stroke - x_v)
                    vol_rate = -area_b * r[1, i]
                uk, s_new = k.chamber_command(table, kv, p, dp, p, vol, vol_rate,
                                              params[v + k.V_KP], params[v + k.V_SPOOL_GAIN],
                                              s_hat[kv], params[v + k.V_SPOOL_A],
                                              params[k.P_N_POLY], params[k.P_RT],
                                              params[k.P_DZ_FRACTION])
                s_hat[kv] = s_new
                p_d[j, kv] = p
                dp_d[j, kv] = dp
                u[j, kv] = uk


def load_forces(x_c: np.ndarray, nominal: RigParams) -> np.ndarray:
    """Nominal gravity load on the cylinders, ``F_load = -J(x_C)^T m_p g e_g``, N, (N, 3)."""
    ld = nominal.load
    weight = ld.payload_mass_kg * ld.gravity_m_s2 * np.asarray(ld.gravity_direction, float)
    x = np.atleast_2d(np.asarray(x_c, dtype=float))
    return -kinematics.cylinder_forces_from_end_effector_force(
        x, np.broadcast_to(weight, x.shape), nominal.geometry)


def flatness_feedforward(x_flag: np.ndarray, nominal: RigParams, params: ControllerParams,
                         valve_map: ValveMap) -> Feedforward:
    """Feedforward of the cascaded controller along the cylinder flag ``x_flag``.

    Parameters
    ----------
    x_flag : ndarray, shape (4, N, 3)
        Desired cylinder positions and derivatives (m, m/s, m/s^2, m/s^3), sampled at the
        controller's rate.
    nominal : RigParams
        The controller's nominal rig.
    params : ControllerParams
        Controller settings (gains, pressure level, friction feed-forward, rates).
    valve_map : ValveMap
        The identified valve maps the controller inverts.

    Returns
    -------
    Feedforward
    """
    x_flag = np.asarray(x_flag, dtype=np.float64)
    if x_flag.ndim != 3 or x_flag.shape[0] != 4 or x_flag.shape[2] != N_CYLINDERS:
        raise ValueError(f"x_flag must have shape (4, N, 3), got {x_flag.shape}")
    n = x_flag.shape[1]
    p = pack_cascaded_params(nominal, params)
    ref = np.ascontiguousarray(x_flag.transpose(1, 0, 2))
    f_load = np.ascontiguousarray(load_forces(x_flag[0], nominal))
    force = np.empty((n, N_CYLINDERS))
    p_d = np.empty((n, 2 * N_CYLINDERS))
    dp_d = np.empty((n, 2 * N_CYLINDERS))
    u = np.empty((n, 2 * N_CYLINDERS))
    sat = np.zeros((n, N_CYLINDERS), dtype=np.int64)
    _feedforward_loop(p, valve_map.packed(), ref, f_load, force, p_d, dp_d, u, sat)
    return Feedforward(force, p_d, dp_d, u, sat)
