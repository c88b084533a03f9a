r"""Inner pressure loop of one chamber: inverse pressure dynamics, inverse valve map, spool.

The polytropic chamber (``docs/MODEL.md`` eq. (6)) with volume ``V`` and volume rate
``V'`` (``V' = A_A x'`` for chamber A, ``V' = -A_B x'`` for chamber B):

.. math::

    \dot p = \frac{n}{V} \left(R T \dot m - p \dot V\right)

is inverted for the mass flow that gives the commanded pressure rate

.. math::

    \dot p_{cmd} = \dot p_d + k_p (p_d - p), \qquad
    \dot m_d = \frac{V}{n R T}\, \dot p_{cmd} + \frac{p \dot V}{R T},

so that, with an exact valve inverse and an instantaneous valve, the pressure error would
decay as :math:`\dot e_p = -k_p e_p`. For chamber A this is
:math:`\dot m_{A,d} = \frac{V_A}{nRT}\dot p_{A,cmd} + \frac{p_A A_A \dot x}{RT}`, for
chamber B the last term is :math:`-\frac{p_B A_B \dot x}{RT}` (``docs/MODEL.md`` eq. (13)).
The desired spool position is :math:`s_d = f^{-1}(\dot m_d, p)` (identified valve map).

Spool lag: the valve's spool follows its input with a first-order lag of nominal time
constant :math:`\tau` (3 ms, three control periods), which a plain :math:`k_p = 1/T_p` law
would turn into a lightly damped resonance of the pressure loop near 100 Hz. The
controller keeps the spool model :math:`\hat s` (exact discretisation
:math:`\hat s_{k+1} = a \hat s_k + (1 - a) u_k`, :math:`a = e^{-T/\tau}`, fed with the
saturated ``u``) and commands

.. math::

    u_k = \mathrm{sat}\left(\hat s_k + g (s_d - \hat s_k)\right).

``k_p`` and ``g`` together are a state feedback on the pressure error and the spool. With
a linear valve beyond its dead zone (the inverse map takes care of the rest) and ``u``
held over the sample, the pressure error :math:`e = p_d - p` (flow in pressure-rate units)
obeys

.. math::

    \begin{pmatrix} e \\ s \end{pmatrix}_{k+1} =
    \begin{pmatrix} 1 - \beta_2 k_e & -(\beta_1 + \beta_2 k_s) \\
                    (1 - a) k_e & a + (1 - a) k_s \end{pmatrix}
    \begin{pmatrix} e \\ s \end{pmatrix}_k, \quad
    \beta_1 = \tau (1 - a),\ \beta_2 = T - \beta_1,\ k_e = g k_p,\ k_s = 1 - g,

whose trace and determinant are linear in :math:`(k_e, k_s)`:

.. math::

    -\beta_2 k_e + (1 - a) k_s = z_1 + z_2 - 1 - a, \qquad
    ((1 - a)\beta_1 - a \beta_2) k_e + (1 - a) k_s = z_1 z_2 - a.

:func:`pressure_loop_gains` solves them for the poles :math:`z_1 = e^{-T/T_p}` (the
pressure-loop time constant) and :math:`z_2 = e^{-T/\tau_c}` (the closed-loop spool pole;
``tau_c = 0`` puts it at 0, deadbeat). Both poles real: no resonance, so the observer,
which sees the measured force, cannot close a second loop around a peak.

Valve smoothness. The plain inverse jumps across the dead zone when the demanded flow
changes sign (a tiny flow of either sign maps to ``|s_d|`` just beyond the dead zone), so
sensor noise on ``p`` flipped the valves between the two sides every sample. Two changes
keep the command smooth without touching the loop equations above:

- a valve inverse continuous through zero flow (:func:`valve_inverse_smooth`): with
  :math:`\dot m_\varepsilon = \varepsilon\, |f(\pm 1, p)|` (a fraction
  ``deadzone_linear_fraction`` of the full flow on the side the demand asks for),

  .. math::

      s_d = f^{-1}(\dot m_d, p) \ \text{for}\ |\dot m_d| \ge \dot m_\varepsilon,
      \qquad
      s_d = \frac{|\dot m_d|}{\dot m_\varepsilon} f^{-1}(\pm\dot m_\varepsilon, p)
      \ \text{inside};

- a pressure observer per chamber (``pressure_observer_hz`` ``f_o``, 0: off) whose
  estimate the loop feeds back instead of the noisy reading: the chamber model with the
  mapped flow of the modelled spool predicts, the reading corrects,

  .. math::

      \hat p_k = \bar p_k + L_p (p_{meas,k} - \bar p_k), \quad
      \bar p_{k+1} = \hat p_k + T \frac{n}{V}\left(R T f(\tfrac{1}{2}(\hat s_k
      + \hat s_{k+1}), \hat p_k) - \hat p_k \dot V\right), \quad
      L_p = 1 - e^{-2\pi f_o T},

  so the estimate follows the modelled pressure rate without lag and filters only the
  unmodelled part (noise, flow-map error) with the bandwidth ``f_o``.

Compiled kernels (:mod:`tumourmimic.control._kernels`): :func:`flow_demand`
``(p_d, p_d', p, V, V', k_p, n, RT) -> m'_d``; :func:`spool_command`
``(s_d, s_hat, g) -> u``; :func:`chamber_command` ``(table, valve, p_d, p_d', p, V, V', k_p,
g, s_hat, a, n, RT, eps) -> (u, s_hat_next)``, the whole loop of one chamber for one
sample; :func:`valve_inverse_smooth` and :func:`pressure_predict` (the observer's
prediction).
"""

from __future__ import annotations

import math

from tumourmimic.control._kernels import (
    chamber_command,
    flow_demand,
    pressure_predict,
    spool_command,
    valve_inverse_smooth,
)

__all__ = ["chamber_command", "flow_demand", "pressure_loop_gains", "pressure_predict",
           "spool_command", "valve_inverse_smooth"]


def pressure_loop_gains(dt_s: float, spool_tau_s: float, time_constant_s: float,
                        spool_pole_s: float) -> tuple[float, float]:
    """Pressure gain ``k_p`` (1/s) and spool gain ``g`` for the two closed-loop poles.

    Solves the trace/determinant equations of the module docstring for
    ``z_1 = exp(-T/T_p)`` and ``z_2 = exp(-T/tau_c)`` (0 when ``spool_pole_s`` is 0).

    Parameters
    ----------
    dt_s : float, s, control period ``T``
    spool_tau_s : float, s, nominal spool time constant ``tau``
    time_constant_s : float, s, pressure-loop time constant ``T_p``
    spool_pole_s : float, s, closed-loop spool time constant ``tau_c`` (0: deadbeat)

    Returns
    -------
    k_p : float, 1/s
    g : float
    """
    a = math.exp(-dt_s / spool_tau_s)
    beta1 = spool_tau_s * (1.0 - a)
    beta2 = dt_s - beta1
    z1 = math.exp(-dt_s / time_constant_s)
    z2 = math.exp(-dt_s / spool_pole_s) if spool_pole_s > 0.0 else 0.0
    # [[-b2, 1-a], [(1-a) b1 - a b2, 1-a]] (k_e, k_s) = (z1 + z2 - 1 - a, z1 z2 - a)
    m11, m12 = -beta2, 1.0 - a
    m21, m22 = (1.0 - a) * beta1 - a * beta2, 1.0 - a
    r1, r2 = z1 + z2 - 1.0 - a, z1 * z2 - a
    det = m11 * m22 - m12 * m21
    k_e = (r1 * m22 - m12 * r2) / det
    k_s = (m11 * r2 - m21 * r1) / det
    g = 1.0 - k_s
    return k_e / g, g
