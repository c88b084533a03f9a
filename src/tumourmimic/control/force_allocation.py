r"""Force allocation: desired piston force -> desired chamber pressures (and their rates).

Two conditions fix the two pressures of a cylinder: the force (paper eq. 4),

.. math::

    A_A p_{A,d} - A_B p_{B,d} - p_0 (A_A - A_B) = \Delta F_d,

and the pressure level (it sets the pneumatic stiffness and keeps both valves away from
the ends of their pressure range),

.. math::

    A_A p_{A,d} + A_B p_{B,d} = S, \qquad S = (A_A + A_B)(p_0 + p_{level}).

With :math:`F' = \Delta F_d + p_0 (A_A - A_B)`:

.. math::

    p_{A,d} = \frac{S + F'}{2 A_A}, \qquad p_{B,d} = \frac{S - F'}{2 A_B},
    \qquad \dot p_{A,d} = \frac{\dot F'}{2 A_A}, \quad \dot p_{B,d} = -\frac{\dot F'}{2 A_B}.

Both pressures must stay in :math:`[p_{lo}, p_{hi}] = [p_0 + \delta, p_S - \delta]`. The
force is first clipped to what that box allows,
:math:`F' \in [A_A p_{lo} - A_B p_{hi},\ A_A p_{hi} - A_B p_{lo}]` (saturation, reported
for the anti-windup); then, if one pressure would leave the box, the level condition is
given up: that pressure sits on its bound and the other follows from the force equation,
which always holds. The rates follow the active branch (zero for a pressure on its bound,
the whole force rate on the other; both zero in saturation).
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def allocate(force_n: float, force_rate_n_s: float, area_a: float, area_b: float,
             p_ambient: float, level_sum: float, p_lo: float, p_hi: float
             ) -> tuple[float, float, float, float, int]:
    """Desired pressures and rates for one cylinder (equations in the module docstring).

    Parameters
    ----------
    force_n : float, N
        Desired piston force ``dF_d``.
    force_rate_n_s : float, N/s
        Its time derivative ``dF_d'``.
    area_a, area_b : float, m^2
        Piston areas ``A_A`` (cap side) and ``A_B`` (rod side).
    p_ambient : float, Pa
        ``p_0``.
    level_sum : float, N
        ``S = A_A p_A + A_B p_B`` of the level condition.
    p_lo, p_hi : float, Pa absolute
        Bounds of both desired pressures.

    Returns
    -------
    p_a, p_b : float, Pa
        Desired chamber pressures.
    dp_a, dp_b : float, Pa/s
        Their rates.
    saturation : int
        0 inside the limits, +1 when the force was clipped at its maximum, -1 at its
        minimum.
    """
    f = force_n + p_ambient * (area_a - area_b)
    df = force_rate_n_s
    f_max = area_a * p_hi - area_b * p_lo
    f_min = area_a * p_lo - area_b * p_hi
    if f >= f_max:
        return p_hi, p_lo, 0.0, 0.0, 1
    if f <= f_min:
        return p_lo, p_hi, 0.0, 0.0, -1
    p_a = (level_sum + f) / (2.0 * area_a)
    dp_a = df / (2.0 * area_a)
    dp_b = -df / (2.0 * area_b)
    # Interval of p_A for which p_B = (A_A p_A - F') / A_B stays inside [p_lo, p_hi].
    a_lo = max(p_lo, (f + area_b * p_lo) / area_a)
    a_hi = min(p_hi, (f + area_b * p_hi) / area_a)
    if p_a < a_lo:
        p_a = a_lo
        if a_lo == p_lo:
            dp_a = 0.0
            dp_b = -df / area_b
        else:
            dp_a = df / area_a
            dp_b = 0.0
    elif p_a > a_hi:
        p_a = a_hi
        if a_hi == p_hi:
            dp_a = 0.0
            dp_b = -df / area_b
        else:
            dp_a = df / area_a
            dp_b = 0.0
    return p_a, (area_a * p_a - f) / area_b, dp_a, dp_b, 0


def allocate_pressures(force_n: float, force_rate_n_s: float, area_a: float, area_b: float,
                       p_ambient: float, p_supply: float, level_gauge_pa: float,
                       margin_pa: float) -> tuple[np.ndarray, int]:
    """Python front end of :func:`allocate` with the level and bounds from the settings.

    Returns
    -------
    pressures : ndarray, shape (4,)
        ``(p_A,d, p_B,d, p_A,d', p_B,d')``, Pa and Pa/s.
    saturation : int
        0, +1 or -1 (see :func:`allocate`).
    """
    level = (area_a + area_b) * (p_ambient + level_gauge_pa)
    p_a, p_b, dp_a, dp_b, sat = allocate(float(force_n), float(force_rate_n_s), area_a, area_b,
                                         p_ambient, level, p_ambient + margin_pa,
                                         p_supply - margin_pa)
    return np.array([p_a, p_b, dp_a, dp_b]), sat
