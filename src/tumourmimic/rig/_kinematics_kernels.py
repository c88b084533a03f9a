r"""The compiled slider-crank kinematics that the twin, the controllers and the supervisor share.

The same maps as :mod:`tumourmimic.rig.kinematics` (see ``docs/MODEL.md``, "Kinematics"),
one point at a time, float64 only, no allocation, never raising. The slider-crank law is
the one of :mod:`tumourmimic.rig.slider_crank`, compiled here (numpy runs the same
functions over arrays in :mod:`tumourmimic.rig.kinematics`). Each user packs the
geometry into its own parameter vector with :func:`pack_kinematics`, a block of
``N_KN`` entries (prefix ``KN_``) that holds the two slider-cranks of cylinders 1 and 2
(``N_CR`` entries each, prefix ``CR_``, crank ``i`` at ``KN_CRANK + N_CR i``) and the rod.

Per crank, with base distance ``a``, lever arm ``r``, home crank angle ``gamma0``, the
cylinder length ``s`` and the rod angle ``phi`` (alpha for cylinder 1, beta for 2):

.. math::

    s(\phi) = \sqrt{a^2 + r^2 - 2 a r \cos(\phi + \gamma_0)}, \qquad
    x_C = s(\phi) - s_{home} + x_{C,home}, \qquad s_{home} = s(0).

Beyond the crank's reach (possible only past the end stops, since
:func:`tumourmimic.rig.load_rig` checks that the strokes stay clear of the dead points)
:func:`crank_angle` saturates at the dead point instead of returning NaN, so that a
compiled loop never carries NaN forward.

The scalar helpers, and the law's functions in them, are inlined into their callers
(numba compiles inlined code with the caller's flags, so the twin's fast-math kernels and
the controller's exact ones each get their own arithmetic from one source).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tumourmimic._kernel_cache import guard_kernel_cache
from tumourmimic._layout import Slots
from tumourmimic.rig import slider_crank
from tumourmimic.rig.params import Geometry

__all__ = [
    "CR_A",
    "CR_COS_G0",
    "CR_GAMMA0",
    "CR_R",
    "CR_SIN_G0",
    "CR_S_HOME",
    "CR_X_HOME",
    "KN_CRANK",
    "KN_ROD_HOME",
    "KN_X3_HOME",
    "N_CR",
    "N_KN",
    "crank_angle",
    "crank_angle_at",
    "crank_position",
    "pack_kinematics",
]

# ------------------------------------------------------------------ one slider-crank
_cr = Slots("CR_")
CR_A = _cr()          # m, base distance a
CR_R = _cr()          # m, lever arm r
CR_GAMMA0 = _cr()     # rad, crank angle gamma0 at the home pose
CR_COS_G0 = _cr()     # 1, cos(gamma0)
CR_SIN_G0 = _cr()     # 1, sin(gamma0)
CR_S_HOME = _cr()     # m, cylinder length s at the home pose
CR_X_HOME = _cr()     # m, piston position x_C at the home pose
N_CR = _cr.size

# ------------------------------------------------------------------ the mechanism
_kn = Slots("KN_")
KN_CRANK = _kn(2 * N_CR)  # the slider-cranks of cylinders 1 and 2
KN_ROD_HOME = _kn()       # m, pivot-to-mimic distance l at the home pose
KN_X3_HOME = _kn()        # m, home position of cylinder 3 (l = l_home + x_3 - x_3,home)
N_KN = _kn.size


def pack_kinematics(geometry: Geometry, out: np.ndarray, start: int) -> None:
    """Write the mechanism block (``KN_*``, ``N_KN`` entries) at ``out[start:]``.

    Parameters
    ----------
    geometry : Geometry, SI
    out : float64 array, receives the block
    start : int, index of the block's first entry
    """
    for i in range(2):
        a, r, g0, s_home, x_home = slider_crank.crank_constants(geometry, i)
        o = start + KN_CRANK + N_CR * i
        out[o + CR_A] = a
        out[o + CR_R] = r
        out[o + CR_GAMMA0] = g0
        out[o + CR_COS_G0] = math.cos(g0)
        out[o + CR_SIN_G0] = math.sin(g0)
        out[o + CR_S_HOME] = s_home
        out[o + CR_X_HOME] = x_home
    out[start + KN_ROD_HOME] = geometry.rod_length_home_m
    out[start + KN_X3_HOME] = geometry.home_cylinder_position_m[2]


_inline = njit(cache=True, inline="always")

# the law, compiled (inlined: each caller's own flags apply)
_crank_length = _inline(slider_crank.crank_length)
_crank_cosine = _inline(slider_crank.crank_cosine)
_crank_sine_squared = _inline(slider_crank.crank_sine_squared)
_cylinder_length = _inline(slider_crank.cylinder_length)
_piston_position = _inline(slider_crank.piston_position)


@njit(cache=True, _nrt=False)
def crank_position(p: np.ndarray, o: int, phi: float) -> float:
    """Cylinder position x_C (m) of the crank block at ``p[o:]`` at rod angle ``phi`` (rad).

    ``T1^-1`` of one rotary axis: ``x_C = s(phi) - s_home + x_C,home``.
    """
    s = _crank_length(p[o + CR_A], p[o + CR_R], math.cos(phi + p[o + CR_GAMMA0]))
    return _piston_position(s, p[o + CR_S_HOME], p[o + CR_X_HOME])


@_inline
def crank_angle(x: float, a: float, r: float, cos_g0: float, sin_g0: float, s_home: float,
                x_home: float) -> tuple[float, float, float]:
    r"""Rod angle of one rotary axis at piston position ``x`` (part of T1), no trigonometry.

    .. math::

        s = s_{home} + (x - x_{home}), \quad
        \cos\theta = \frac{a^2 + r^2 - s^2}{2 a r}, \quad \theta = \varphi + \gamma_0,
        \quad \frac{d\varphi}{dx} = \frac{s}{a r \sin\theta}

    (the cylinder lengthens by exactly the piston travel; ``theta`` in (0, pi)). Scalar
    arguments only: array arguments of an inlined helper cost reference-count updates
    in callers compiled with the numba runtime.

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
    s = _cylinder_length(x, s_home, x_home)
    c = min(1.0, max(-1.0, _crank_cosine(a, r, s)))
    st = math.sqrt(max(_crank_sine_squared(c), 1e-300))
    # phi = theta - gamma0 by the difference formulas: no acos / sin / cos in the RHS.
    cos_phi = c * cos_g0 + st * sin_g0
    sin_phi = st * cos_g0 - c * sin_g0
    return cos_phi, sin_phi, s / (a * r * st)


@_inline
def crank_angle_at(p: np.ndarray, o: int, x: float) -> tuple[float, float, float]:
    """:func:`crank_angle` of the crank block at ``p[o:]``."""
    return crank_angle(x, p[o + CR_A], p[o + CR_R], p[o + CR_COS_G0], p[o + CR_SIN_G0],
                       p[o + CR_S_HOME], p[o + CR_X_HOME])


guard_kernel_cache(__name__, slider_crank)
