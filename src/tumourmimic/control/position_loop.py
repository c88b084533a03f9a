r"""Flatness-based position loop of one cylinder (outer loop), with integral action.

The cylinder position :math:`x_C` is a flat output of eq. (4): given its reference flag
:math:`(x_d, \dot x_d, \ddot x_d, \dddot x_d)` the force that produces it is
:math:`m \ddot x_d + F_U`. With the observer's estimates :math:`\hat x, \hat v, \hat F_U`
the control law is

.. math::

    \Delta F_d = \hat m \left(\ddot x_d - k_1 (\hat v - \dot x_d) - k_0 (\hat x - x_d)
                 - k_I \textstyle\int (\hat x - x_d)\, dt\right) + \hat F_U,

and the feed-forward of the desired pressure rates uses its derivative along the
reference (the reference jerk):

.. math::

    \Delta\dot F_d = \hat m\, \dddot x_d .

With a perfect force and disturbance estimate the tracking error
:math:`e = x - x_d` obeys :math:`\dddot e + k_1 \ddot e + k_0 \dot e + k_I e = 0`; the gains
place its poles at :math:`(s^2 + 2\zeta\omega s + \omega^2)(s + r\omega)`,
:math:`\omega = 2\pi f`:

.. math::

    k_1 = (2\zeta + r)\,\omega, \qquad k_0 = (1 + 2\zeta r)\,\omega^2, \qquad
    k_I = r\,\omega^3.

Friction feed-forward (optional): the nominal Coulomb force in the direction of the
reference velocity, smoothed over a velocity scale :math:`v_f`,

.. math::

    F_{ff} = \kappa F_{C,nom} \tanh(\dot x_d / v_f), \qquad
    \dot F_{ff} = \kappa F_{C,nom} \left(1 - \tanh^2(\dot x_d / v_f)\right)
                   \ddot x_d / v_f,

is added to :math:`\Delta F_d` (and its rate); the observer then estimates only the rest
of :math:`F_U`, so that at a reversal it has the flip of the friction force
:math:`2 F_C` less to catch up with.

Anti-windup: the integral stops integrating while the force allocation saturates in the
direction that would grow it, and its force contribution :math:`\hat m k_I \int e` is
clamped to :math:`\pm F_{I,max}`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np


def position_gains(bandwidth_hz: float, damping: float, integral_ratio: float
                   ) -> tuple[float, float, float]:
    """Gains ``(k0 1/s^2, k1 1/s, kI 1/s^3)`` from the pole placement of the module docstring."""
    w = 2.0 * math.pi * bandwidth_hz
    r = integral_ratio
    return (1.0 + 2.0 * damping * r) * w * w, (2.0 * damping + r) * w, r * w**3


@nb.njit(cache=True)
def position_law(x_hat: float, v_hat: float, f_u_hat: float, ref: np.ndarray, i: int,
                 integral: float, mass: float, k0: float, k1: float, k_i: float
                 ) -> tuple[float, float]:
    """Desired force and its rate (module docstring); the integral is passed in, not updated.

    Parameters
    ----------
    x_hat, v_hat, f_u_hat : float
        Observer estimates, m, m/s, N.
    ref : ndarray, shape (4, 3)
        Reference flag of the cylinders: ``ref[k, i]`` the k-th derivative of ``x_d``, m.
    i : int
        Cylinder.
    integral : float, m s
        :math:`\\int (\\hat x - x_d) dt`.
    mass, k0, k1, k_i : float
        Nominal reduced mass (kg) and gains.

    Returns
    -------
    force, force_rate : float, N and N/s
    """
    e = x_hat - ref[0, i]
    de = v_hat - ref[1, i]
    force = mass * (ref[2, i] - k1 * de - k0 * e - k_i * integral) + f_u_hat
    return force, mass * ref[3, i]


@nb.njit(cache=True)
def friction_feedforward(v_ref: float, a_ref: float, amplitude: float, v_scale: float
                         ) -> tuple[float, float]:
    """Friction feed-forward ``F_ff`` (N) and its rate (N/s), module docstring.

    Parameters
    ----------
    v_ref, a_ref : float, m/s and m/s^2, reference velocity and acceleration
    amplitude : float, N, ``kappa F_C,nom`` (0: off)
    v_scale : float, m/s, ``v_f``
    """
    if amplitude == 0.0:
        return 0.0, 0.0
    th = math.tanh(v_ref / v_scale)
    return amplitude * th, amplitude * (1.0 - th * th) * a_ref / v_scale


@nb.njit(cache=True)
def integrate_error(integral: float, error: float, dt: float, saturation: int,
                    limit: float) -> float:
    """Anti-windup integration of the position error ``error = x_hat - x_d`` (m).

    ``saturation`` is the force allocation's flag of the last outer step: +1 (force at its
    maximum) blocks integration of negative errors (they ask for more force), -1 blocks
    positive ones. ``limit`` (m s) clamps the result.
    """
    if (saturation > 0 and error < 0.0) or (saturation < 0 and error > 0.0):
        return integral
    out = integral + dt * error
    if out > limit:
        return limit
    if out < -limit:
        return -limit
    return out
