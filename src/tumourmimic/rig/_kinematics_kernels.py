r"""Compiled scalar kinematics for the hot loops (controller step, twin right-hand side).

The same equations as :mod:`tumourmimic.rig.kinematics` (paper eq. 1-3), one point at a
time, float64 only, no allocation, never raising. The geometry comes as the vector built
by :func:`tumourmimic.rig.kinematics.geometry_vector` (layout ``GEO_*`` there); results
are written into caller-owned arrays ``out``. Crank index ``i`` is 0 for cylinder 1
(alpha) and 1 for cylinder 2 (beta).

Beyond the crank's reach (possible only past the end stops, since
:func:`tumourmimic.rig.load_rig` checks that the strokes stay clear of the dead points)
:func:`crank_angle` saturates at the dead point instead of returning NaN, so that a
compiled loop never carries NaN forward.
"""

from __future__ import annotations

import math

from numba import njit

from tumourmimic.rig.kinematics import (
    GEO_BASE,
    GEO_GAMMA0,
    GEO_HOME,
    GEO_LEVER,
    GEO_ROD_HOME,
    N_GEOMETRY,
)

__all__ = [
    "GEO_BASE",
    "GEO_GAMMA0",
    "GEO_HOME",
    "GEO_LEVER",
    "GEO_ROD_HOME",
    "N_GEOMETRY",
    "crank_angle",
    "crank_position",
    "crank_rate",
    "cylinder_forces_from_end_effector_force",
    "cylinders_from_sensors",
    "end_effector_from_cylinders",
    "end_effector_jacobian",
    "joints_from_cylinders",
]


@njit(cache=True)
def _crank_length(geo, i, gamma):
    a = geo[GEO_BASE + i]
    r = geo[GEO_LEVER + i]
    return math.sqrt(a * a + r * r - 2.0 * a * r * math.cos(gamma))


@njit(cache=True)
def crank_position(geo, i, theta):
    """Cylinder position x_C (m) of crank ``i`` at rod angle ``theta`` (rad); T1^-1."""
    g0 = geo[GEO_GAMMA0 + i]
    return _crank_length(geo, i, theta + g0) - _crank_length(geo, i, g0) + geo[GEO_HOME + i]


@njit(cache=True)
def crank_angle(geo, i, x):
    """Rod angle theta (rad) of crank ``i`` at cylinder position ``x`` (m); T1 (eq. 1)."""
    a = geo[GEO_BASE + i]
    r = geo[GEO_LEVER + i]
    g0 = geo[GEO_GAMMA0 + i]
    s = x - geo[GEO_HOME + i] + _crank_length(geo, i, g0)
    c = (a * a + r * r - s * s) / (2.0 * a * r)
    c = min(1.0, max(-1.0, c))
    return math.atan2(math.sqrt((1.0 - c) * (1.0 + c)), c) - g0


@njit(cache=True)
def crank_rate(geo, i, theta):
    """d x_C / d theta (m/rad) of crank ``i`` at rod angle ``theta``: a r sin(gamma) / s."""
    a = geo[GEO_BASE + i]
    r = geo[GEO_LEVER + i]
    gamma = theta + geo[GEO_GAMMA0 + i]
    return a * r * math.sin(gamma) / _crank_length(geo, i, gamma)


@njit(cache=True)
def cylinders_from_sensors(geo, alpha, beta, x3, out):
    """Cylinder positions (m) from the sensor readings alpha, beta (rad) and x_C3 (m).

    ``out`` : float64 array, shape (3,), receives ``(x_C1, x_C2, x_C3)``.
    """
    out[0] = crank_position(geo, 0, alpha)
    out[1] = crank_position(geo, 1, beta)
    out[2] = x3


@njit(cache=True)
def joints_from_cylinders(geo, x, out):
    """Generalised coordinates (alpha rad, beta rad, l m) from cylinder positions, eq. (1).

    ``x`` : shape (3,), m. ``out`` : shape (3,).
    """
    out[0] = crank_angle(geo, 0, x[0])
    out[1] = crank_angle(geo, 1, x[1])
    out[2] = geo[GEO_ROD_HOME] + x[2] - geo[GEO_HOME + 2]


@njit(cache=True)
def end_effector_from_cylinders(geo, x, out):
    """End-effector position r_ee (m, LR, AP, CC from home) from cylinder positions.

    ``r_ee = T2(T1(x_C)) - (0, 0, l_home)``. ``x`` : shape (3,), m. ``out`` : shape (3,).
    """
    alpha = crank_angle(geo, 0, x[0])
    beta = crank_angle(geo, 1, x[1])
    length = geo[GEO_ROD_HOME] + x[2] - geo[GEO_HOME + 2]
    cb = math.cos(beta)
    out[0] = length * math.sin(beta)
    out[1] = -length * math.sin(alpha) * cb
    out[2] = length * math.cos(alpha) * cb - geo[GEO_ROD_HOME]


@njit(cache=True)
def end_effector_jacobian(geo, x, out):
    """Jacobian J = d r_ee / d x_C (rows LR, AP, CC; columns cylinders 1, 2, 3).

    ``x`` : shape (3,), m. ``out`` : shape (3, 3), m/m.
    """
    alpha = crank_angle(geo, 0, x[0])
    beta = crank_angle(geo, 1, x[1])
    length = geo[GEO_ROD_HOME] + x[2] - geo[GEO_HOME + 2]
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    da = 1.0 / crank_rate(geo, 0, alpha)
    db = 1.0 / crank_rate(geo, 1, beta)
    out[0, 0] = 0.0
    out[0, 1] = length * cb * db
    out[0, 2] = sb
    out[1, 0] = -length * ca * cb * da
    out[1, 1] = length * sa * sb * db
    out[1, 2] = -sa * cb
    out[2, 0] = -length * sa * cb * da
    out[2, 1] = -length * ca * sb * db
    out[2, 2] = ca * cb


@njit(cache=True)
def cylinder_forces_from_end_effector_force(geo, x, f_ee, out):
    """Cylinder forces (N) statically equivalent to an end-effector force: J^T F_ee.

    ``x`` : shape (3,), m. ``f_ee`` : shape (3,), N, (LR, AP, CC). ``out`` : shape (3,).
    """
    alpha = crank_angle(geo, 0, x[0])
    beta = crank_angle(geo, 1, x[1])
    length = geo[GEO_ROD_HOME] + x[2] - geo[GEO_HOME + 2]
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    fx, fy, fz = f_ee[0], f_ee[1], f_ee[2]
    out[0] = length * cb * (-ca * fy - sa * fz) / crank_rate(geo, 0, alpha)
    out[1] = length * (cb * fx + sa * sb * fy - ca * sb * fz) / crank_rate(geo, 1, beta)
    out[2] = sb * fx - sa * cb * fy + ca * cb * fz

