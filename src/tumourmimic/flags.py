r"""Flags: a value together with its derivatives up to the jerk, and the rules to build them.

A *flag* is an array whose first axis holds a function and its derivatives,
``flag[j] = d^j f / dt^j`` for ``j = 0 .. ORDERS - 1`` (value, velocity, acceleration,
jerk); the other axes are whatever the function is sampled over (time, cylinders, axes).
The motion library, the learned corrections and the run schedule all describe their
references this way, and the flatness-based controller needs exactly these four entries
(see ``docs/MODEL.md``, "Flatness-based control").

This module holds the one C3 smoothstep, the product (Leibniz) and composition (chain)
rules, and the smooth steps and windows built from them.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "ORDERS",
    "chain",
    "leibniz",
    "smoothstep",
    "smoothstep_integral",
    "step",
    "window",
]

#: Entries of a flag: value and its first, second and third derivative (jerk).
ORDERS = 4

#: The C3 smoothstep S(x) = 35 x^4 - 84 x^5 + 70 x^6 - 20 x^7 and its derivatives.
_S = np.polynomial.Polynomial([0.0, 0.0, 0.0, 0.0, 35.0, -84.0, 70.0, -20.0])
_S_DERIVS = tuple(_S.deriv(j) if j else _S for j in range(8))
_S_INTEGRAL = _S.integ()

FloatArray = NDArray[np.float64]


def smoothstep(x: ArrayLike, n_derivatives: int = ORDERS - 1) -> FloatArray:
    r"""The C3 smoothstep and its derivatives, clamped outside [0, 1].

    .. math::

        S(x) = 35 x^4 - 84 x^5 + 70 x^6 - 20 x^7, \quad 0 \le x \le 1,

    with :math:`S = 0` for :math:`x < 0` and :math:`S = 1` for :math:`x > 1`. The first,
    second and third derivatives vanish at both ends, so the clamped function is C3: a
    step or a blend built from it keeps a flag continuous up to the jerk.

    Parameters
    ----------
    x : array-like, any shape, dimensionless
    n_derivatives : int, highest derivative returned

    Returns
    -------
    ndarray, shape (n_derivatives + 1, *x.shape)
        ``S, S', S'', ...`` with respect to ``x``.
    """
    x = np.asarray(x, dtype=float)
    xc = np.clip(x, 0.0, 1.0)
    inside = (x > 0.0) & (x < 1.0)
    out = np.empty((n_derivatives + 1, *x.shape))
    out[0] = _S(xc)
    for j in range(1, n_derivatives + 1):
        out[j] = np.where(inside, _S_DERIVS[j](xc), 0.0) if j < 8 else 0.0
    return out


def smoothstep_integral(x: ArrayLike) -> FloatArray:
    r"""Exact integral :math:`\int_0^x S(\xi)\,d\xi` of :func:`smoothstep` for 0 <= x <= 1.

    .. math:: \int_0^x S = 7 x^5 - 14 x^6 + 10 x^7 - \tfrac{5}{2} x^8, \quad \int_0^1 S = 1/2.
    """
    return _S_INTEGRAL(np.clip(np.asarray(x, dtype=float), 0.0, 1.0))


def leibniz(a: ArrayLike, b: ArrayLike) -> FloatArray:
    r"""Flag of a product: :math:`(ab)^{(k)} = \sum_j \binom{k}{j} a^{(j)} b^{(k-j)}`.

    Parameters
    ----------
    a, b : array-like, shape (M, ...)
        Flags of the two factors with the same number ``M`` of entries; they broadcast
        over the other axes.

    Returns
    -------
    ndarray, shape (M, ...)
        Flag of the product.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    rows = []
    for k in range(a.shape[0]):
        # highest derivative of ``a`` first
        total = a[k] * b[0]
        for j in range(1, k + 1):
            c = math.comb(k, j)
            total = total + (c * a[k - j] if c != 1 else a[k - j]) * b[j]
        rows.append(total)
    return np.stack(rows)


def chain(g: ArrayLike, inner: ArrayLike) -> FloatArray:
    r"""Flag of a composition :math:`g(\theta(t))` (Faà di Bruno to the third order).

    .. math::

        F' = g'\theta', \quad F'' = g''\theta'^2 + g'\theta'', \quad
        F''' = g'''\theta'^3 + 3 g''\theta'\theta'' + g'\theta'''

    Parameters
    ----------
    g : array-like, shape (4, ...)
        Derivatives of the outer function with respect to its argument, evaluated at
        :math:`\theta(t)`.
    inner : array-like, shape (4, ...)
        Flag of the inner function :math:`\theta(t)` (broadcastable against ``g[0]``).

    Returns
    -------
    ndarray, shape (4, ...)
        Flag of the composition with respect to ``t``.
    """
    g = np.asarray(g, dtype=float)
    inner = np.asarray(inner, dtype=float)
    d1, d2, d3 = inner[1], inner[2], inner[3]
    return np.stack(
        [
            g[0] * np.ones_like(d1),
            g[1] * d1,
            g[2] * d1**2 + g[1] * d2,
            g[3] * d1**3 + 3.0 * g[2] * d1 * d2 + g[1] * d3,
        ]
    )


def step(t_s: ArrayLike, length_s: float, t0_s: float = 0.0,
         n_derivatives: int = ORDERS - 1) -> FloatArray:
    r"""A C3 step from 0 to 1 over ``[t0, t0 + L]`` and its time derivatives.

    .. math::

        w(t) = S((t - t_0) / L), \qquad w^{(j)}(t) = S^{(j)}((t - t_0)/L) / L^j,

    0 before ``t0``, 1 after ``t0 + L`` (:func:`smoothstep`); ``L = 0`` is a unit step at
    ``t0``.

    Parameters
    ----------
    t_s : array-like, shape (N,), s
    length_s : float, s, length ``L`` of the transition
    t0_s : float, s, start of the transition
    n_derivatives : int, highest derivative returned

    Returns
    -------
    ndarray, shape (n_derivatives + 1, N)
        ``w^{(j)}`` in 1/s^j.
    """
    t = np.asarray(t_s, dtype=float)
    if length_s <= 0.0:
        out = np.zeros((n_derivatives + 1, *t.shape))
        out[0] = (t >= t0_s).astype(float)
        return out
    s = smoothstep((t - t0_s) / length_s, n_derivatives)
    return s / length_s ** np.arange(n_derivatives + 1).reshape((-1,) + (1,) * t.ndim)


def window(t_s: ArrayLike, duration_s: float, ramp_in_s: float,
           ramp_out_s: float) -> FloatArray:
    r"""A C3 window: 0 outside ``[0, D]``, ramped in and out by the smoothstep.

    .. math::

        w(t) = \begin{cases}
            S(t / T_\mathrm{in})            & 0 \le t < T_\mathrm{in} \\
            1                               & T_\mathrm{in} \le t \le D - T_\mathrm{out} \\
            S((D - t) / T_\mathrm{out})     & D - T_\mathrm{out} < t \le D \\
            0                               & \text{outside } [0, D]
        \end{cases}

    with the derivatives of the falling ramp :math:`S^{(j)} \cdot (-1/T_\mathrm{out})^j`
    (chain rule). The two ramps must not overlap (``T_in + T_out <= D``).

    Parameters
    ----------
    t_s : array-like, shape (N,), s
    duration_s : float, s, run length ``D``
    ramp_in_s, ramp_out_s : float, s, ramp lengths (0: no ramp)

    Returns
    -------
    ndarray, shape (4, N)
        :math:`w, w', w'', w'''` in 1, 1/s, 1/s^2, 1/s^3.
    """
    t = np.asarray(t_s, dtype=float).reshape(-1)
    out = np.zeros((ORDERS, t.size))
    out[0] = ((t >= 0) & (t <= duration_s)).astype(float)
    if ramp_in_s > 0:
        rising = t < ramp_in_s
        out[:, rising] = step(t[rising], ramp_in_s)
    if ramp_out_s > 0:
        falling = t > duration_s - ramp_out_s
        s = smoothstep((duration_s - t[falling]) / ramp_out_s)
        out[:, falling] = s * ((-1.0 / ramp_out_s) ** np.arange(ORDERS))[:, None]
    return out
