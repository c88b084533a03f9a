r"""The slider-crank law of the two rotary axes (cylinders 1 and 2), written once.

A cylinder of length ``s`` (m) joins the base point to the crank pin; the base distance
``a`` (m), the lever arm ``r`` (m) and the crank angle ``gamma`` (rad, ``gamma = theta +
gamma0``, ``theta`` the rod angle alpha or beta, ``gamma0`` its home value) close the
triangle (the law of cosines, ``docs/MODEL.md``, "Kinematics"):

.. math::

    s = \sqrt{a^2 + r^2 - 2 a r \cos\gamma}, \qquad
    \cos\gamma = \frac{a^2 + r^2 - s^2}{2 a r}, \qquad
    s = s_{home} + (x_C - x_{C,home}), \quad s_{home} = s(\gamma_0),

the last because the cylinder lengthens by exactly the piston travel ``x_C`` (m).

The functions are plain arithmetic, valid on floats and on numpy arrays alike:
:mod:`tumourmimic.rig.kinematics` runs them over arrays, and
:mod:`tumourmimic.rig._kinematics_kernels` compiles them (numba, inlined) into the
point-wise kernels of the twin, the controllers and the supervisor. Both therefore apply
the same floating-point operations in the same order.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np

from tumourmimic.rig.params import Geometry

__all__ = [
    "crank_constants",
    "crank_cosine",
    "crank_length",
    "crank_sine_squared",
    "cylinder_length",
    "piston_position",
]

#: A float or a numpy array of floats.
Value = TypeVar("Value", float, np.ndarray)


def crank_length(a: float, r: float, cos_gamma: Value) -> Value:
    """Cylinder length ``s = sqrt(a^2 + r^2 - 2 a r cos(gamma))``, m (law of cosines)."""
    return np.sqrt(a * a + r * r - 2.0 * a * r * cos_gamma)


def crank_cosine(a: float, r: float, s: Value) -> Value:
    """``cos(gamma) = (a^2 + r^2 - s^2) / (2 a r)`` from the cylinder length ``s`` (m).

    Beyond the crank's reach (``s > a + r`` or ``s < |a - r|``) the value lies outside
    ``[-1, 1]``; each caller decides what that means (NaN or the dead point).
    """
    return (a * a + r * r - s * s) / (2.0 * a * r)


def crank_sine_squared(cos_gamma: Value) -> Value:
    """``sin(gamma)^2 = (1 - cos gamma)(1 + cos gamma)``: full precision near ``cos = +-1``."""
    return (1.0 - cos_gamma) * (1.0 + cos_gamma)


def cylinder_length(x_c: Value, s_home: float, x_home: float) -> Value:
    """Cylinder length ``s = s_home + (x_C - x_C,home)``, m, at piston position ``x_C`` (m)."""
    return s_home + (x_c - x_home)


def piston_position(s: Value, s_home: float, x_home: float) -> Value:
    """Piston position ``x_C = s - s_home + x_C,home``, m, at cylinder length ``s`` (m)."""
    return s - s_home + x_home


def crank_constants(geometry: Geometry, i: int) -> tuple[float, float, float, float, float]:
    """``(a, r, gamma0, s_home, x_home)`` of the slider-crank of cylinder ``i`` (0 or 1), SI."""
    a = geometry.base_distance_m[i]
    r = geometry.lever_arm_m[i]
    g0 = geometry.crank_angle_home_rad[i]
    return a, r, g0, float(crank_length(a, r, math.cos(g0))), geometry.home_cylinder_position_m[i]
