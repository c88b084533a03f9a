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

The loop is :func:`~tumourmimic.control._kernels.feedforward_along`, compiled with the
controller's kernels in their one module (so numba's on-disk cache sees every change).
"""

from __future__ import annotations

from dataclasses import dataclass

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
    k.feedforward_along(p, valve_map.packed(), ref, f_load, force, p_d, dp_d, u, sat,
                        np.zeros(2 * N_CYLINDERS))
    return Feedforward(force, p_d, dp_d, u, sat)
