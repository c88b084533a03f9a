"""Small exact-derivative helpers shared by the motion models.

Every function here returns a *flag*: an array whose first axis holds the value and its
first three derivatives, ``flag[j] = d^j f / dx^j``, ``j = 0..3``.
"""

from __future__ import annotations

import numpy as np

#: Number of entries in a flag: value, 1st, 2nd and 3rd derivative.
ORDERS = 4

# S(x) = 35 x^4 - 84 x^5 + 70 x^6 - 20 x^7 and its derivatives, highest power first.
_S = np.poly1d([-20.0, 70.0, -84.0, 35.0, 0.0, 0.0, 0.0, 0.0])
_S_DERIVS = (_S, _S.deriv(1), _S.deriv(2), _S.deriv(3))
_S_INTEGRAL = _S.integ()


def smoothstep7(x: np.ndarray) -> np.ndarray:
    r"""C3 smoothstep (7th-order polynomial) and its derivatives, clamped outside [0, 1].

    .. math::

        S(x) = 35 x^4 - 84 x^5 + 70 x^6 - 20 x^7, \quad 0 \le x \le 1,

    with :math:`S = 0` for :math:`x < 0` and :math:`S = 1` for :math:`x > 1`. The first,
    second and third derivatives vanish at both ends, so the clamped function is C3 and
    its jerk is continuous.

    Parameters
    ----------
    x : ndarray
        Argument (dimensionless), any shape.

    Returns
    -------
    ndarray, shape (4, *x.shape)
        ``S, S', S'', S'''`` with respect to ``x``.
    """
    x = np.asarray(x, dtype=float)
    xc = np.clip(x, 0.0, 1.0)
    inside = (x > 0.0) & (x < 1.0)
    out = np.empty((ORDERS, *x.shape))
    out[0] = _S_DERIVS[0](xc)
    for j in range(1, ORDERS):
        out[j] = np.where(inside, _S_DERIVS[j](xc), 0.0)
    return out


def smoothstep7_integral(x: np.ndarray) -> np.ndarray:
    r"""Exact integral :math:`\int_0^x S(\xi)\,d\xi` of :func:`smoothstep7` for 0 <= x <= 1.

    .. math:: \int_0^x S = 7 x^5 - 14 x^6 + 10 x^7 - \tfrac{5}{2} x^8, \quad \int_0^1 S = 1/2.
    """
    return _S_INTEGRAL(np.clip(np.asarray(x, dtype=float), 0.0, 1.0))


def leibniz(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    r"""Flag of a product: :math:`(ab)^{(k)} = \sum_j \binom{k}{j} a^{(j)} b^{(k-j)}`.

    Parameters
    ----------
    a, b : ndarray, shape (4, ...)
        Flags of the two factors (broadcastable after the first axis).

    Returns
    -------
    ndarray, shape (4, ...)
        Flag of the product.
    """
    return np.stack(
        [
            a[0] * b[0],
            a[1] * b[0] + a[0] * b[1],
            a[2] * b[0] + 2.0 * a[1] * b[1] + a[0] * b[2],
            a[3] * b[0] + 3.0 * a[2] * b[1] + 3.0 * a[1] * b[2] + a[0] * b[3],
        ]
    )


def chain(g: np.ndarray, inner: np.ndarray) -> np.ndarray:
    r"""Flag of a composition :math:`g(\theta(t))` (Faà di Bruno to third order).

    .. math::

        F' = g'\theta', \quad F'' = g''\theta'^2 + g'\theta'', \quad
        F''' = g'''\theta'^3 + 3 g''\theta'\theta'' + g'\theta'''

    Parameters
    ----------
    g : ndarray, shape (4, ...)
        Derivatives of the outer function with respect to its argument, evaluated at
        :math:`\theta(t)`.
    inner : ndarray, shape (4, ...)
        Flag of the inner function :math:`\theta(t)` (broadcastable against ``g[0]``).

    Returns
    -------
    ndarray, shape (4, ...)
        Flag of the composition with respect to ``t``.
    """
    d1, d2, d3 = inner[1], inner[2], inner[3]
    return np.stack(
        [
            g[0] * np.ones_like(d1),
            g[1] * d1,
            g[2] * d1**2 + g[1] * d2,
            g[3] * d1**3 + 3.0 * g[2] * d1 * d2 + g[1] * d3,
        ]
    )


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
