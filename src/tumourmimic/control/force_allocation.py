r"""Force allocation: desired piston force -> desired chamber pressures (and their rates).

Two conditions fix the two pressures of a cylinder: the force (``docs/MODEL.md`` eq. (4)),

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

import numpy as np

from tumourmimic.control._kernels import allocate

__all__ = ["allocate", "allocate_pressures"]


def allocate_pressures(force_n: float, force_rate_n_s: float, area_a: float, area_b: float,
                       p_ambient: float, p_supply: float, level_gauge_pa: float,
                       margin_pa: float) -> tuple[np.ndarray, int]:
    """The allocation of the module docstring for one cylinder (Python front end).

    The compiled :func:`allocate` takes ``(force, force_rate, A_A, A_B, p_0, S, p_lo,
    p_hi)`` and returns ``(p_A, p_B, p_A', p_B', saturation)``; here ``S`` and the bounds
    come from the pressure level and margin.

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
