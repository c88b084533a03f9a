r"""Flatness-based position loop of one cylinder (outer loop), with integral action.

The cylinder position :math:`x_C` is a flat output of ``docs/MODEL.md`` eq. (4): given
its reference flag :math:`(x_d, \dot x_d, \ddot x_d, \dddot x_d)` the force that produces it is
:math:`m \ddot x_d + F_U`. With the observer's estimates :math:`\hat x, \hat v, \hat F_U`
the control law is

.. math::

    \Delta F_d = \hat m \left(\ddot x_d - k_1 (\hat v - \dot x_d) - k_0 (\hat x - x_d)
                 - k_I \textstyle\int (\hat x - x_d)\, dt\right) + \hat F_U,

and the feed-forward of the desired pressure rates uses its derivative along the
reference (the reference jerk):

.. math::

    \Delta\dot F_d = \hat m\, \dddot x_d .

(The feedback terms are not differentiated along the estimated motion: the estimated
acceleration that would need is too noisy and makes tracking worse.)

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

Compiled kernels (:mod:`tumourmimic.control._kernels`): :func:`position_law`
``(x_hat, v_hat, F_U_hat, ref, i, integral, m, k0, k1, kI) -> (dF_d, dF_d')``,
:func:`friction_feedforward` ``(x_d', x_d'', kappa F_C, v_f) -> (F_ff, F_ff')``,
:func:`integrate_error` ``(integral, e, T_outer, saturation, limit) -> integral``.
"""

from __future__ import annotations

import math

from tumourmimic.control._kernels import friction_feedforward, integrate_error, position_law

__all__ = ["friction_feedforward", "integrate_error", "position_gains", "position_law"]


def position_gains(bandwidth_hz: float, damping: float, integral_ratio: float
                   ) -> tuple[float, float, float]:
    """Gains ``(k0 1/s^2, k1 1/s, kI 1/s^3)`` from the pole placement of the module docstring."""
    w = 2.0 * math.pi * bandwidth_hz
    r = integral_ratio
    return (1.0 + 2.0 * damping * r) * w * w, (2.0 * damping + r) * w, r * w**3
