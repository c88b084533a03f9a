"""Exact derivatives of the breathing-shape functions of the motion models.

Every function here returns the derivatives of a function of its argument,
``out[j] = d^j g / dx^j``, ``j = 0 .. ORDERS - 1``, for :func:`tumourmimic.flags.chain`.
"""

from __future__ import annotations

import numpy as np

from tumourmimic.flags import ORDERS


def _signed_power(c: np.ndarray, p: float) -> np.ndarray:
    """``sign(c) |c|^p``: equals ``c^p`` for odd integer ``p``."""
    return np.sign(c) * np.abs(c) ** p


def cos_power_flag(x: np.ndarray, m: float) -> np.ndarray:
    r"""Derivatives of :math:`|\cos x|^m` with respect to ``x`` (``m = 2n``).

    With :math:`c = \cos x`, :math:`s = \sin x`:

    .. math::

        g   &= |c|^m \\
        g'  &= -m\, s\, \mathrm{sgn}(c)|c|^{m-1} \\
        g'' &= m\,[(m-1)|c|^{m-2} - m |c|^m] \\
        g'''&= m\, s\,[m^2\,\mathrm{sgn}(c)|c|^{m-1}
                       - (m-1)(m-2)\,\mathrm{sgn}(c)|c|^{m-3}]

    For an even integer ``m`` these are the derivatives of :math:`\cos^m x`; the absolute
    value extends the Lujan shape to real ``n``. The third derivative is finite for
    ``m = 2`` and ``m >= 3``.

    Parameters
    ----------
    x : ndarray
        Argument, rad.
    m : float
        Exponent, ``m = 2`` or ``m >= 3``.

    Returns
    -------
    ndarray, shape (4, *x.shape)
    """
    c = np.cos(x)
    s = np.sin(x)
    ac = np.abs(c)
    out = np.empty((ORDERS, *np.shape(x)))
    out[0] = ac**m
    odd1 = _signed_power(c, m - 1.0)
    out[1] = -m * s * odd1
    out[2] = m * ((m - 1.0) * ac ** (m - 2.0) - m * ac**m)
    coeff3 = (m - 1.0) * (m - 2.0)
    # For m = 2 the |c|^(m-3) term has a zero coefficient; skipping it avoids 0 * inf.
    term3 = 0.0 if coeff3 == 0.0 else coeff3 * _signed_power(c, m - 3.0)
    out[3] = m * s * (m * m * odd1 - term3)
    return out


def sine_flag(x: np.ndarray) -> np.ndarray:
    r"""Derivatives of :math:`\sin x`: :math:`\sin(x + j\pi/2)`, ``j = 0..3``."""
    s = np.sin(x)
    c = np.cos(x)
    return np.stack([s, c, -s, -c])
