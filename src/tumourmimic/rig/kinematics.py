r"""Kinematics of the 3-axis mimic mechanism (``docs/MODEL.md`` eq. (1)-(3)), vectorised.

Three coordinate sets, all SI:

- cylinder positions ``x_C = (x_C1, x_C2, x_C3)``, m, each from its cylinder's A-side end;
- generalised coordinates ``phi = (alpha, beta, l)``: two rod angles (rad) and the
  pivot-to-mimic distance (m);
- end-effector position, m, axes (LR, AP, CC): ``r_03`` in the pivot frame, or
  ``r_ee = r_03 - (0, 0, l_home)`` measured from the home pose (what the motion library
  describes; the home pose is ``r_ee = 0``).

The maps:

.. math::

    \varphi = T_1(x_C) \;\text{(1)}, \qquad r_{03} = T_2(\varphi) \;\text{(2)}, \qquad
    x_C = T_1^{-1}(T_2^{-1}(r_{03})) \;\text{(3)}

with the gimballed rod

.. math::

    T_2(\alpha, \beta, l) = l\,(\sin\beta,\; -\sin\alpha\cos\beta,\; \cos\alpha\cos\beta)

and, for the rotary axes (cylinder 1 turns ``theta_1 = alpha``, cylinder 2 turns
``theta_2 = beta``), a slider-crank of base distance ``a``, lever arm ``r`` and home crank
angle ``gamma0``:

.. math::

    s_i(\theta) = \sqrt{a_i^2 + r_i^2 - 2 a_i r_i \cos(\theta + \gamma_{0,i})}, \qquad
    x_{C,i} = s_i(\theta_i) - s_i(0) + x_{C,i,home}, \qquad
    x_{C,3} = l - l_{home} + x_{C,3,home}.

``T_1`` takes the crank branch ``0 < theta + gamma0 < pi`` (the side of the base line the
crank is on at home). Every function takes shape ``(3,)`` or ``(N, 3)`` (any leading
shape); trajectory flags have a leading axis of time derivatives. A Jacobian takes what
its map takes and adds a trailing ``(3, 3)``: row ``i`` is the map's output ``i``, column
``j`` its input ``j``. Points outside a map's domain (a cylinder length the crank cannot reach)
give NaN, never a silently clipped value; :func:`check_workspace_inside_strokes` is the
gate that makes sure the workspace never gets there.

The slider-crank law itself is written once, in :mod:`tumourmimic.rig.slider_crank`:
these functions run it over arrays, the compiled point-wise kernels of the hot loops
(:mod:`tumourmimic.rig._kinematics_kernels`) compile the same functions.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tumourmimic.errors import RigParameterError
from tumourmimic.flags import ORDERS
from tumourmimic.rig.params import Geometry, RigParams
from tumourmimic.rig.slider_crank import (
    crank_constants,
    crank_cosine,
    crank_length,
    crank_sine_squared,
    cylinder_length,
    piston_position,
)

#: The crank must stay this far (rad) from its dead points gamma = 0, pi: there
#: d theta / d x_C and the cylinder force that holds a load grow like 1 / sin(gamma).
MIN_CRANK_DEAD_POINT_DISTANCE_RAD = math.radians(5.0)

FloatArray = NDArray[np.float64]


# ----------------------------------------------------------------------------- helpers


def _points(x: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim < 1 or arr.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (3,) or (N, 3), got {arr.shape}")
    return arr


def _matrix(rows: tuple[tuple[FloatArray | float, ...], ...], lead: tuple[int, ...]
            ) -> FloatArray:
    """A ``(*lead, 3, 3)`` array from its nine entries, row by row (arrays or scalars)."""
    out = np.empty((*lead, 3, 3))
    for i, row in enumerate(rows):
        for j, entry in enumerate(row):
            out[..., i, j] = entry
    return out


def _t1_slopes(phi: FloatArray, geometry: Geometry) -> tuple[FloatArray, FloatArray]:
    r""":math:`\partial x_{C,i} / \partial\theta_i` of the two cranks at ``phi``."""
    slopes = []
    for i in (0, 1):
        a, r, g0, _, _ = crank_constants(geometry, i)
        slopes.append(_crank_derivatives(phi[..., i] + g0, a, r)[1])
    return slopes[0], slopes[1]


def _crank_gamma(s: FloatArray, a: float, r: float) -> FloatArray:
    """Crank angle gamma in [0, pi] from the cylinder length s (law of cosines)."""
    c = crank_cosine(a, r, s)
    # atan2 with sin = sqrt((1 - c)(1 + c)) keeps full precision where arccos would lose
    # digits near c = +-1; |c| > 1 (out of reach) gives NaN.
    with np.errstate(invalid="ignore"):
        return np.arctan2(np.sqrt(crank_sine_squared(c)), c)


def _crank_derivatives(gamma: FloatArray, a: float, r: float
                       ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    r"""s and its first three derivatives with respect to the crank angle.

    From :math:`s^2 = a^2 + r^2 - 2ar\cos\gamma` differentiated three times:
    :math:`s s' = ar\sin\gamma`, :math:`s'^2 + s s'' = ar\cos\gamma`,
    :math:`3 s' s'' + s s''' = -ar\sin\gamma`.
    """
    ar = a * r
    sin_g, cos_g = np.sin(gamma), np.cos(gamma)
    s = crank_length(a, r, cos_g)
    s1 = ar * sin_g / s
    s2 = (ar * cos_g - s1 * s1) / s
    s3 = (-ar * sin_g - 3.0 * s1 * s2) / s
    return s, s1, s2, s3


# ----------------------------------------------------------------------------- eq. (1)


def t1(x_c: ArrayLike, geometry: Geometry) -> FloatArray:
    r"""Generalised coordinates from cylinder positions, MODEL.md eq. (1).

    .. math::

        \theta_i = \arccos\frac{a_i^2 + r_i^2 - s_i^2}{2 a_i r_i} - \gamma_{0,i},\quad
        s_i = x_{C,i} - x_{C,i,home} + s_i(0), \qquad
        l = l_{home} + x_{C,3} - x_{C,3,home}

    Parameters
    ----------
    x_c : array-like, shape (3,) or (N, 3), m
        Cylinder positions from the A-side ends, cylinders 1, 2, 3.
    geometry : Geometry

    Returns
    -------
    phi : ndarray, same shape, (alpha rad, beta rad, l m)
        NaN where a cylinder length is out of its crank's reach.

    See also
    --------
    t1_inverse, t1_jacobian
    """
    x = _points(x_c, "x_c")
    phi = np.empty_like(x)
    for i in (0, 1):
        a, r, g0, s_home, x_home = crank_constants(geometry, i)
        phi[..., i] = _crank_gamma(cylinder_length(x[..., i], s_home, x_home), a, r) - g0
    phi[..., 2] = geometry.rod_length_home_m + x[..., 2] - geometry.home_cylinder_position_m[2]
    return phi


def t1_inverse(phi: ArrayLike, geometry: Geometry) -> FloatArray:
    r"""Cylinder positions from generalised coordinates, the inverse of eq. (1).

    .. math::

        x_{C,i} = s_i(\theta_i) - s_i(0) + x_{C,i,home}\;(i = 1, 2;\;
        \theta_1 = \alpha,\ \theta_2 = \beta), \qquad
        x_{C,3} = l - l_{home} + x_{C,3,home}

    Takes ``phi`` as :func:`t1` returns it and returns ``x_c`` as :func:`t1` takes it.
    See also :func:`t1_inverse_jacobian`.
    """
    p = _points(phi, "phi")
    x = np.empty_like(p)
    for i in (0, 1):
        a, r, g0, s_home, x_home = crank_constants(geometry, i)
        x[..., i] = piston_position(crank_length(a, r, np.cos(p[..., i] + g0)), s_home, x_home)
    x[..., 2] = p[..., 2] - geometry.rod_length_home_m + geometry.home_cylinder_position_m[2]
    return x


def t1_jacobian(x_c: ArrayLike, geometry: Geometry) -> FloatArray:
    r"""Jacobian of eq. (1), :math:`\partial\varphi / \partial x_C` (diagonal).

    .. math::

        \frac{\partial\theta_i}{\partial x_{C,i}} = \frac{s_i}{a_i r_i \sin(\theta_i +
        \gamma_{0,i})}, \qquad \frac{\partial l}{\partial x_{C,3}} = 1

    The reciprocal of :func:`t1_inverse_jacobian` at ``t1(x_c)``; takes what :func:`t1`
    takes. Rows (alpha, beta, l), columns cylinders 1, 2, 3; rad/m and m/m.
    """
    x = _points(x_c, "x_c")
    d1, d2 = _t1_slopes(t1(x, geometry), geometry)
    return _matrix(((1.0 / d1, 0.0, 0.0), (0.0, 1.0 / d2, 0.0), (0.0, 0.0, 1.0)), x.shape[:-1])


def t1_inverse_jacobian(phi: ArrayLike, geometry: Geometry) -> FloatArray:
    r"""Jacobian of the inverse of eq. (1), :math:`\partial x_C / \partial\varphi` (diagonal).

    .. math::

        \frac{\partial x_{C,i}}{\partial\theta_i} = \frac{a_i r_i \sin(\theta_i +
        \gamma_{0,i})}{s_i(\theta_i)}, \qquad \frac{\partial x_{C,3}}{\partial l} = 1

    Takes what :func:`t1_inverse` takes. Rows cylinders 1, 2, 3, columns (alpha, beta, l);
    m/rad and m/m. See also :func:`t1_jacobian`.
    """
    p = _points(phi, "phi")
    d1, d2 = _t1_slopes(p, geometry)
    return _matrix(((d1, 0.0, 0.0), (0.0, d2, 0.0), (0.0, 0.0, 1.0)), p.shape[:-1])


# ----------------------------------------------------------------------------- eq. (2)


def t2(phi: ArrayLike) -> FloatArray:
    r"""End-effector position in the pivot frame from generalised coordinates, eq. (2).

    .. math::

        r_{03} = l\,(\sin\beta,\; -\sin\alpha\cos\beta,\; \cos\alpha\cos\beta)

    Parameters
    ----------
    phi : array-like, shape (3,) or (N, 3)
        (alpha rad, beta rad, l m).

    Returns
    -------
    r_03 : ndarray, same shape, m, axes (LR, AP, CC) from the pivot
        Subtract ``(0, 0, geometry.rod_length_home_m)`` for the end-effector coordinates.

    See also
    --------
    t2_inverse, t2_jacobian
    """
    p = _points(phi, "phi")
    alpha, beta, length = p[..., 0], p[..., 1], p[..., 2]
    cb = np.cos(beta)
    return np.stack(
        [length * np.sin(beta), -length * np.sin(alpha) * cb, length * np.cos(alpha) * cb],
        axis=-1,
    )


def t2_inverse(r_03: ArrayLike) -> FloatArray:
    r"""Generalised coordinates from the end-effector position in the pivot frame.

    The inverse of eq. (2), for points in front of the pivot (CC component > 0):

    .. math::

        \alpha = \operatorname{atan2}(-y, z), \quad
        \beta = \operatorname{atan2}(x, \sqrt{y^2 + z^2}), \quad
        l = \sqrt{x^2 + y^2 + z^2}

    Parameters
    ----------
    r_03 : array-like, shape (3,) or (N, 3), m, axes (LR, AP, CC) = (x, y, z) from the pivot

    Returns
    -------
    phi : ndarray, same shape, (alpha rad, beta rad, l m)

    See also
    --------
    t2, t2_inverse_jacobian
    """
    r = _points(r_03, "r_03")
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    rho = np.hypot(y, z)
    return np.stack([np.arctan2(-y, z), np.arctan2(x, rho), np.hypot(x, rho)], axis=-1)


def t2_jacobian(phi: ArrayLike) -> FloatArray:
    r"""Jacobian of eq. (2), :math:`\partial r_{03} / \partial\varphi`.

    .. math::

        \frac{\partial r_{03}}{\partial(\alpha, \beta, l)} = \begin{pmatrix}
        0 & l\cos\beta & \sin\beta \\
        -l\cos\alpha\cos\beta & l\sin\alpha\sin\beta & -\sin\alpha\cos\beta \\
        -l\sin\alpha\cos\beta & -l\cos\alpha\sin\beta & \cos\alpha\cos\beta
        \end{pmatrix}

    Takes what :func:`t2` takes. Rows (LR, AP, CC), columns (alpha, beta, l); m/rad and
    m/m. See also :func:`t2_inverse_jacobian`.
    """
    p = _points(phi, "phi")
    alpha, beta, length = p[..., 0], p[..., 1], p[..., 2]
    sa, ca, sb, cb = np.sin(alpha), np.cos(alpha), np.sin(beta), np.cos(beta)
    return _matrix(((0.0, length * cb, sb),
                    (-length * ca * cb, length * sa * sb, -sa * cb),
                    (-length * sa * cb, -length * ca * sb, ca * cb)), p.shape[:-1])


def t2_inverse_jacobian(r_03: ArrayLike) -> FloatArray:
    r"""Jacobian of the inverse of eq. (2), :math:`\partial\varphi / \partial r_{03}`.

    With :math:`\rho = \sqrt{y^2 + z^2}` and :math:`l = |r_{03}|`:

    .. math::

        \frac{\partial(\alpha, \beta, l)}{\partial(x, y, z)} = \begin{pmatrix}
        0 & -z/\rho^2 & y/\rho^2 \\
        \rho/l^2 & -x y/(\rho l^2) & -x z/(\rho l^2) \\
        x/l & y/l & z/l
        \end{pmatrix}

    Takes what :func:`t2_inverse` takes. Rows (alpha, beta, l), columns (LR, AP, CC);
    rad/m and m/m. See also :func:`t2_jacobian`.
    """
    r = _points(r_03, "r_03")
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    rho2 = y * y + z * z
    rho = np.sqrt(rho2)
    l2 = rho2 + x * x
    length = np.sqrt(l2)
    return _matrix(((0.0, -z / rho2, y / rho2),
                    (rho / l2, -x * y / (rho * l2), -x * z / (rho * l2)),
                    (x / length, y / length, z / length)), r.shape[:-1])


# ----------------------------------------------------------------------------- eq. (3)


def _home_offset(geometry: Geometry) -> FloatArray:
    return np.array([0.0, 0.0, geometry.rod_length_home_m])


def end_effector_from_cylinders(x_c: ArrayLike, geometry: Geometry) -> FloatArray:
    r"""End-effector position from cylinder positions (forward of eq. 3).

    .. math::

        r_{ee} = T_2(T_1(x_C)) - (0, 0, l_{home})

    Parameters
    ----------
    x_c : array-like, shape (3,) or (N, 3), m
    geometry : Geometry

    Returns
    -------
    r_ee : ndarray, same shape, m, axes (LR, AP, CC) from the home pose

    See also
    --------
    cylinders_from_end_effector, jacobian
    """
    return t2(t1(x_c, geometry)) - _home_offset(geometry)


def cylinders_from_end_effector(r_ee: ArrayLike, geometry: Geometry) -> FloatArray:
    r"""Cylinder positions from the end-effector position, MODEL.md eq. (3).

    .. math::

        x_C = T_1^{-1}(T_2^{-1}(r_{ee} + (0, 0, l_{home})))

    Parameters
    ----------
    r_ee : array-like, shape (3,) or (N, 3), m, axes (LR, AP, CC) from the home pose
    geometry : Geometry

    Returns
    -------
    x_c : ndarray, same shape, m

    See also
    --------
    end_effector_from_cylinders, jacobian_inverse, cylinder_flag_from_end_effector
    """
    r = _points(r_ee, "r_ee")
    return t1_inverse(t2_inverse(r + _home_offset(geometry)), geometry)


def jacobian(x_c: ArrayLike, geometry: Geometry) -> FloatArray:
    r"""Jacobian of the whole mechanism, :math:`J = \partial r_{ee} / \partial x_C`.

    .. math::

        J(x_C) = \frac{\partial T_2}{\partial\varphi}(T_1(x_C))\,
                 \frac{\partial T_1}{\partial x_C}(x_C)

    By virtual work, a force ``F_ee`` on the end effector is balanced by the cylinder
    forces ``F_cyl = J^T F_ee`` (see :func:`cylinder_forces_from_end_effector_force`).

    Takes what :func:`end_effector_from_cylinders` takes. Rows (LR, AP, CC), columns
    cylinders 1, 2, 3; m/m. See also :func:`jacobian_inverse`.
    """
    x = _points(x_c, "x_c")
    return t2_jacobian(t1(x, geometry)) @ t1_jacobian(x, geometry)


def jacobian_inverse(r_ee: ArrayLike, geometry: Geometry) -> FloatArray:
    r"""Inverse Jacobian, :math:`J^{-1} = \partial x_C / \partial r_{ee}`.

    The transmission ratio: metres of cylinder travel per metre of end-effector travel.

    .. math::

        J^{-1}(r_{ee}) = \frac{\partial T_1^{-1}}{\partial\varphi}(\varphi)\,
                         \frac{\partial T_2^{-1}}{\partial r_{03}}(r_{03}), \qquad
        r_{03} = r_{ee} + (0, 0, l_{home}),\; \varphi = T_2^{-1}(r_{03})

    Takes what :func:`cylinders_from_end_effector` takes. Rows cylinders 1, 2, 3, columns
    (LR, AP, CC); m/m. See also :func:`jacobian`.
    """
    r03 = _points(r_ee, "r_ee") + _home_offset(geometry)
    return t1_inverse_jacobian(t2_inverse(r03), geometry) @ t2_inverse_jacobian(r03)


def cylinder_forces_from_end_effector_force(x_c: ArrayLike, f_ee: ArrayLike,
                                            geometry: Geometry) -> FloatArray:
    r"""Cylinder forces statically equivalent to a force on the end effector.

    .. math::

        F_{cyl} = J(x_C)^T F_{ee}

    ``F_cyl[i]`` acts along cylinder ``i``'s positive x direction; for the gravity load
    a cylinder has to hold, ``F_ee = m g e_g`` and the load force in eq. (4) is
    ``F_load = -F_cyl``.

    Parameters
    ----------
    x_c : array-like, shape (3,) or (N, 3), m
    f_ee : array-like, shape (3,) or (N, 3), N, axes (LR, AP, CC)
    geometry : Geometry

    Returns
    -------
    ndarray, shape of the broadcast of ``x_c`` and ``f_ee``, N, cylinders 1, 2, 3

    See also
    --------
    jacobian
    """
    f = _points(f_ee, "f_ee")
    return np.einsum("...ji,...j->...i", jacobian(x_c, geometry), f)


# ----------------------------------------------------------------------------- flags
#
# A jet holds a quantity and its first three time derivatives along axis 0. Composing
# jets with the scalar relations (Faa di Bruno up to third order) maps a flag exactly,
# without finite differences.


def _jet_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Leibniz rule up to the third derivative."""
    return np.stack([
        a[0] * b[0],
        a[1] * b[0] + a[0] * b[1],
        a[2] * b[0] + 2.0 * a[1] * b[1] + a[0] * b[2],
        a[3] * b[0] + 3.0 * (a[2] * b[1] + a[1] * b[2]) + a[0] * b[3],
    ])


def _jet_compose(g0: np.ndarray, g1: np.ndarray, g2: np.ndarray, g3: np.ndarray,
                 u: np.ndarray) -> np.ndarray:
    """Jet of g(u(t)) from g and its first three derivatives at u(t) (Faa di Bruno)."""
    return np.stack([
        g0,
        g1 * u[1],
        g1 * u[2] + g2 * u[1] ** 2,
        g1 * u[3] + 3.0 * g2 * u[1] * u[2] + g3 * u[1] ** 3,
    ])


def _jet_sqrt(q: np.ndarray) -> np.ndarray:
    root = np.sqrt(q[0])
    return _jet_compose(root, 0.5 / root, -0.25 / (q[0] * root), 0.375 / (q[0] * q[0] * root), q)


def _jet_arg(re: np.ndarray, im: np.ndarray) -> np.ndarray:
    """Jet of atan2(im, re), as the imaginary part of the jet of log(re + i im).

    log is analytic, so Faa di Bruno holds in complex arithmetic; this avoids writing out
    the quotient rule of atan2 three times.
    """
    c = re + 1j * im
    c0 = c[0]
    return _jet_compose(np.log(c0), 1.0 / c0, -1.0 / c0**2, 2.0 / c0**3, c).imag


def _jet_sin_cos(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s, c = np.sin(u[0]), np.cos(u[0])
    return _jet_compose(s, c, -s, -c, u), _jet_compose(c, -s, -c, s, u)


def _flag(flag: ArrayLike, name: str) -> tuple[np.ndarray, int]:
    """The flag padded to order 3 (zeros above what was given) and its given order."""
    arr = np.asarray(flag, dtype=np.float64)
    if arr.ndim < 2 or arr.shape[-1] != 3 or not 1 <= arr.shape[0] <= ORDERS:
        raise ValueError(
            f"{name} must have shape (K, N, 3) or (K, 3) with 1 <= K <= 4 (position and up "
            f"to three derivatives), got {arr.shape}"
        )
    k = arr.shape[0]
    if k < ORDERS:
        arr = np.concatenate([arr, np.zeros((ORDERS - k, *arr.shape[1:]))])
    return arr, k


def cylinder_flag_from_end_effector(r_flag: ArrayLike, geometry: Geometry) -> FloatArray:
    r"""Map an end-effector trajectory flag to the cylinder flag, eq. (3) with derivatives.

    The flag holds the position and its first three time derivatives. They are carried
    exactly through :math:`x_C = T_1^{-1}(T_2^{-1}(r_{ee} + (0, 0, l_{home})))` by the
    chain rule up to third order (Faa di Bruno), for a scalar map ``g`` of ``u(t)``:

    .. math::

        \dot g = g' \dot u, \quad \ddot g = g' \ddot u + g'' \dot u^2, \quad
        \dddot g = g' \dddot u + 3 g'' \dot u \ddot u + g''' \dot u^3,

    applied to :math:`l = \sqrt{x^2 + y^2 + z^2}`, :math:`\alpha = \arg(z - i y)`,
    :math:`\beta = \arg(\sqrt{y^2 + z^2} + i x)` and the slider-crank
    :math:`s(\theta)` with :math:`s s' = ar\sin\gamma`, :math:`s'^2 + s s'' = ar\cos\gamma`,
    :math:`3 s' s'' + s s''' = -ar\sin\gamma` (:math:`\gamma = \theta + \gamma_0`).

    Parameters
    ----------
    r_flag : array-like, shape (4, N, 3) or (4, 3), m, m/s, m/s^2, m/s^3
        ``r_flag[k]`` is the k-th time derivative of ``r_ee``, axes (LR, AP, CC), from
        the home pose. Fewer than 4 rows (K < 4) are allowed; missing derivatives count as
        zero and the result has K rows too.
    geometry : Geometry

    Returns
    -------
    x_flag : ndarray, same shape, m, m/s, m/s^2, m/s^3
        ``x_flag[k][..., i]`` is the k-th time derivative of cylinder ``i + 1``'s position.

    See also
    --------
    end_effector_flag_from_cylinders, cylinders_from_end_effector
    """
    r, k = _flag(r_flag, "r_flag")
    x, y, z = r[..., 0], r[..., 1], r[..., 2].copy()
    z[0] += geometry.rod_length_home_m
    yy_zz = _jet_mul(y, y) + _jet_mul(z, z)
    rho = _jet_sqrt(yy_zz)
    phi = (
        _jet_arg(z, -y),
        _jet_arg(rho, x),
        _jet_sqrt(yy_zz + _jet_mul(x, x)),
    )
    out = np.empty_like(r)
    for i in (0, 1):
        a, rr, g0, s_home, x_home = crank_constants(geometry, i)
        theta = phi[i]
        s, s1, s2, s3 = _crank_derivatives(theta[0] + g0, a, rr)
        out[..., i] = _jet_compose(piston_position(s, s_home, x_home), s1, s2, s3, theta)
    out[..., 2] = phi[2]
    out[0, ..., 2] += geometry.home_cylinder_position_m[2] - geometry.rod_length_home_m
    return out[:k]


def end_effector_flag_from_cylinders(x_flag: ArrayLike, geometry: Geometry) -> FloatArray:
    r"""Map a cylinder trajectory flag to the end-effector flag (forward of eq. 3).

    The crank angle follows from the inverse-function rule applied to ``x = s(theta)``:

    .. math::

        \dot\theta = \frac{\dot x}{s'}, \quad
        \ddot\theta = \frac{\ddot x - s''\dot\theta^2}{s'}, \quad
        \dddot\theta = \frac{\dddot x - 3 s''\dot\theta\ddot\theta - s'''\dot\theta^3}{s'},

    then :math:`r_{ee} = l(\sin\beta, -\sin\alpha\cos\beta, \cos\alpha\cos\beta) -
    (0, 0, l_{home})` by the Leibniz rule.

    Parameters
    ----------
    x_flag : array-like, shape (4, N, 3) or (4, 3), m, m/s, m/s^2, m/s^3
        ``x_flag[k]`` is the k-th time derivative of the cylinder positions; K < 4 rows
        are allowed as in :func:`cylinder_flag_from_end_effector`.
    geometry : Geometry

    Returns
    -------
    r_flag : ndarray, same shape, derivatives of ``r_ee`` (LR, AP, CC) from the home pose

    See also
    --------
    cylinder_flag_from_end_effector, end_effector_from_cylinders
    """
    xf, k = _flag(x_flag, "x_flag")
    angles = []
    for i in (0, 1):
        a, rr, g0, s_home, x_home = crank_constants(geometry, i)
        xi = xf[..., i]
        gamma = _crank_gamma(cylinder_length(xi[0], s_home, x_home), a, rr)
        _, s1, s2, s3 = _crank_derivatives(gamma, a, rr)
        th1 = xi[1] / s1
        th2 = (xi[2] - s2 * th1**2) / s1
        th3 = (xi[3] - 3.0 * s2 * th1 * th2 - s3 * th1**3) / s1
        angles.append(np.stack([gamma - g0, th1, th2, th3]))
    length = xf[..., 2].copy()
    length[0] += geometry.rod_length_home_m - geometry.home_cylinder_position_m[2]
    sa, ca = _jet_sin_cos(angles[0])
    sb, cb = _jet_sin_cos(angles[1])
    l_cb = _jet_mul(length, cb)
    out = np.stack([_jet_mul(length, sb), -_jet_mul(l_cb, sa), _jet_mul(l_cb, ca)], axis=-1)
    out[0, ..., 2] -= geometry.rod_length_home_m
    return out[:k]


# ----------------------------------------------------------------------------- workspace


def _box_grid(params: RigParams, n: int = 11) -> FloatArray:
    """Grid over the workspace box, shape (M, 3), r_ee in m.

    Per axis ``n`` evenly spaced values plus 0. The extremes of every cylinder position
    over the box lie on this grid, so the ranges from it are exact, not sampled: x_C1
    (via alpha = atan2(-y, z)) is monotone in y and, for fixed y, in z, so its extremes
    are at corners; x_C2 (via beta = atan2(x, rho), rho = |(y, z)|) is monotone in x and in
    rho, whose minimum over the box is at y = 0; x_C3 (via l = |r_03|) is largest at a
    corner and smallest at x = y = 0. The cranks are monotone between their dead points.
    """
    ws = params.workspace
    axes = [np.union1d(np.linspace(lo, hi, n), [0.0]) for lo, hi in zip(ws.lower_m, ws.upper_m,
                                                                        strict=True)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def _check_geometry(params: RigParams, grid: FloatArray) -> None:
    """Raise when the workspace box or the strokes reach a singularity of the mechanism."""
    geo, ws = params.geometry, params.workspace
    mm = 1e3
    cc_low = geo.rod_length_home_m + ws.lower_m[2]
    if cc_low <= 0.0:
        raise RigParameterError(
            f"the workspace reaches CC = {ws.lower_m[2] * mm:g} mm, at or behind the pivot "
            f"(rod length at home {geo.rod_length_home_m * mm:g} mm); the rod must be longer "
            f"than the workspace's CC travel below home",
            source=f"{params.source}: geometry.rod_length_home_mm",
        )
    phi = t2_inverse(grid + _home_offset(geo))
    margin = MIN_CRANK_DEAD_POINT_DISTANCE_RAD
    for i in (0, 1):
        a, r, g0, s_home, x_home = crank_constants(geo, i)
        gamma = phi[:, i] + g0
        # Over the whole stroke (the twin's piston may go anywhere between its end stops)
        # the crank must not pass a dead point either.
        stroke = params.cylinders[i].stroke_m
        s_ends = cylinder_length(np.array([0.0, stroke]), s_home, x_home)
        gamma_ends = _crank_gamma(s_ends, a, r)
        lo, hi = float(gamma.min()), float(gamma.max())
        if not (margin <= lo and hi <= math.pi - margin):
            raise RigParameterError(
                f"the crank of cylinder {i + 1} would need crank angles "
                f"[{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg to reach the workspace "
                f"box; it must stay {math.degrees(margin):g} deg away from its dead points "
                f"0 and 180 deg",
                source=f"{params.source}: geometry.crank_angle_home_rad",
            )
        if not np.all((gamma_ends >= margin) & (gamma_ends <= math.pi - margin)):
            raise RigParameterError(
                f"over its {stroke * mm:g} mm stroke cylinder {i + 1} would drive its crank "
                f"(lever {r * mm:g} mm, base {a * mm:g} mm) to within "
                f"{math.degrees(margin):g} deg of a dead point (0 or 180 deg) or out of reach",
                source=f"{params.source}: cylinders.stroke_mm",
            )


def cylinder_ranges(params: RigParams) -> FloatArray:
    """Cylinder travel the workspace box needs.

    Parameters
    ----------
    params : RigParams
        Uses ``geometry`` and ``workspace`` (the box ``lower_m`` .. ``upper_m``).

    Returns
    -------
    ndarray, shape (3, 2), m
        ``[min, max]`` of ``x_C`` per cylinder over the whole box (exact: see
        :func:`_box_grid`).

    Raises
    ------
    RigParameterError
        When the box reaches a singularity of the mechanism (behind the pivot, or a crank
        near a dead point); ``source`` names the geometry key.

    See also
    --------
    check_workspace_inside_strokes
    """
    grid = _box_grid(params)
    _check_geometry(params, grid)
    x = cylinders_from_end_effector(grid, params.geometry)
    return np.stack([x.min(axis=0), x.max(axis=0)], axis=-1)


def workspace_contains(params: RigParams, r_ee: ArrayLike) -> np.ndarray | bool:
    """Whether end-effector points lie inside the workspace box (boundary included).

    Parameters
    ----------
    params : RigParams
    r_ee : array-like, shape (3,) or (N, 3), m, (LR, AP, CC) from the home pose

    Returns
    -------
    bool or ndarray of bool, shape (N,)
    """
    r = _points(r_ee, "r_ee")
    ws = params.workspace
    inside = np.all((r >= np.asarray(ws.lower_m)) & (r <= np.asarray(ws.upper_m)), axis=-1)
    return bool(inside) if inside.ndim == 0 else inside


def check_workspace_inside_strokes(params: RigParams) -> None:
    """Check that the whole workspace box is reachable inside the strokes with margin.

    Every point of the box, mapped by eq. (3), must keep at least
    ``workspace.stroke_margin_m`` from both end stops (0 and the stroke) of every cylinder.
    The box is mapped on a grid on which the extremes lie exactly (see :func:`_box_grid`).

    Parameters
    ----------
    params : RigParams

    Raises
    ------
    RigParameterError
        ``source`` is ``"<file>: cylinders.stroke_mm"`` when the needed travel plus both
        margins is longer than the stroke, ``"<file>: geometry.home_cylinder_position_mm"``
        when it would fit but the home position puts it against one end, or the geometry
        key of a singular mechanism (see :func:`cylinder_ranges`). The message gives the
        cylinder, the needed range and the stroke in mm.

    See also
    --------
    cylinder_ranges
    """
    ranges = cylinder_ranges(params)
    margin = params.workspace.stroke_margin_m
    tol = 1e-12  # m; lets a range that exactly touches the margin pass despite rounding
    mm = 1e3
    for i, (lo, hi) in enumerate(ranges):
        stroke = params.cylinders[i].stroke_m
        if lo >= margin - tol and hi <= stroke - margin + tol:
            continue
        # round before formatting, so that -1e-16 m reads 0.000 and not -0.000
        lo_mm, hi_mm = round(lo * mm, 3) + 0.0, round(hi * mm, 3) + 0.0
        need = (f"cylinder {i + 1} needs x_C in [{lo_mm:.3f}, {hi_mm:.3f}] mm "
                f"({(hi - lo) * mm:.3f} mm of travel) for the workspace box, but its "
                f"{stroke * mm:g} mm stroke with {margin * mm:g} mm margin at each end allows "
                f"[{margin * mm:g}, {(stroke - margin) * mm:g}] mm")
        if hi - lo > stroke - 2.0 * margin + tol:
            raise RigParameterError(need, source=f"{params.source}: cylinders.stroke_mm")
        home = params.geometry.home_cylinder_position_m[i]
        shift = (margin - lo) if lo < margin else (stroke - margin - hi)
        raise RigParameterError(
            f"{need}; moving its home position from {home * mm:g} mm by {shift * mm:+.3f} mm "
            f"would fit",
            source=f"{params.source}: geometry.home_cylinder_position_mm",
        )
