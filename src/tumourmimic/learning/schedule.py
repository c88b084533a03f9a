r"""Learning gain over the trials: the Kalman gain of an averaging estimate.

Why the gain must fall
----------------------
On the rig most of the tracking error does not repeat: stick-slip in the Stribeck region
is chaotic and differs from period to period. Per DFT bin ``k`` (or per sample) write the
error of trial ``j`` without correction as ``y_j = r + n_j``: ``r`` the repeating part the
learning should remove, ``n_j`` the non-repeating part, independent between trials with
variance ``sigma^2``. A learning law with a *constant* gain ``g`` (and a loop with
``L G = 1`` in the band, see :mod:`~tumourmimic.learning.heuristic`) is the exponential
average ``Delta_(j+1) = Delta_j + g (y_j - Delta_j)``; its correction keeps the noise

.. math::

    \operatorname{var}(\Delta_\infty - r) = \frac{g}{2 - g}\,\sigma^2

for ever, and the next trial's error variance is ``sigma^2 (1 + g / (2 - g))``: with
``g = 1/2`` a third more non-repeating error inside the Q band. Where ``r^2`` is below
that, the learning makes the error worse (measured on the twin: only a few per cent of the
error variance repeats, so a constant gain of 1/2 loses).

The estimate of ``r`` with the least variance is the Kalman filter of the scalar model

.. math::

    r_{j+1} = r_j + w_j,\quad \operatorname{var} w_j = q, \qquad
    y_j = r_j + n_j,\quad \operatorname{var} n_j = \sigma^2,

whose gain, with ``pi_j = P_j / sigma^2`` and the drift ratio ``lambda = q / sigma^2``, is

.. math::

    g_j = \frac{\pi_j}{1 + \pi_j}, \qquad \pi_{j+1} = \pi_j (1 - g_j) + \lambda
    = g_j + \lambda .

The first gain ``g_0`` sets the prior ``pi_0 = g_0 / (1 - g_0)`` (the ratio of the prior
variance of the repeating error to ``sigma^2``). Without drift (``lambda = 0``)
``g_j = 1 / (j + 1/g_0)``: the correction is the mean of the trials' errors with
``1/g_0 - 1`` virtual error-free trials (shrinkage towards no correction), and the noise it
carries after ``j`` trials is ``sigma^2 / (j + 1/g_0 - 1)``, falling instead of staying at
``g sigma^2 / (2 - g)``. A drift ``lambda > 0`` keeps the gain from going to zero; it tends to

.. math::

    g_\infty = \frac{\sqrt{\lambda^2 + 4\lambda} - \lambda}{2},
    \qquad \lambda = \frac{g_\infty^2}{1 - g_\infty},

so the learning still follows a repeating error that drifts slowly (supply pressure,
temperature, wear), at a steady noise cost ``g_inf / (2 - g_inf) sigma^2``. The schedule is
given here by ``g_inf`` (:attr:`GainSchedule.steady_gain`).

How the laws use it
-------------------
The learner multiplies the law's increment by ``c_j = g_j / g_0`` (``c_0 = 1``):
the heuristic ``Delta+ = Q(Delta + s gamma c_j q^kappa e)`` with ``g_0 = gamma``; the
norm-optimal ``Delta+ = Q(Delta + s c_j delta*)`` with ``g_0 = w_e / (w_e + w_d + w_s)``,
the in-band step of that law for ``|G| = 1``. ``j`` counts the learning updates made;
``s`` is the guard's gain scale. For the norm-optimal law this is the Kalman filter
(stochastic norm-optimal ILC) in which the weight on the change grows as
``w_d + j w_e |G_k|^2``, evaluated where ``|G_k| = 1``.

Convergence: the factors stay in ``(0, 1]``. ``|1 - c z|`` is convex in ``c``, so per bin
``|Q_k (1 - c L_k G_k)| <= |Q_k| max(1, |1 - L_k G_k|)``: whenever the monotone
convergence condition ``|Q_k (1 - L_k G_k)| < 1`` holds for the first gain (and
``|Q_k| < 1``), it holds for every later, smaller gain. With the Q filter on ``Delta`` the
fixed point depends on the gain: the limit is the one of the constant-gain law with
``g_inf``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from tumourmimic.errors import ControllerParameterError


def drift_ratio(steady_gain: float) -> float:
    """Drift ratio ``lambda = g_inf^2 / (1 - g_inf)`` of a steady Kalman gain ``g_inf``."""
    return steady_gain**2 / (1.0 - steady_gain)


def kalman_gains(first_gain: float, steady_gain: float, n: int) -> list[float]:
    r"""The first ``n`` Kalman gains ``g_0 .. g_(n-1)`` (see the module docstring).

    .. math::

        g_{j+1} = \frac{g_j + \lambda}{1 + g_j + \lambda},\qquad
        \lambda = \frac{g_\infty^2}{1 - g_\infty}.

    Parameters
    ----------
    first_gain : float
        ``g_0`` in (0, 1).
    steady_gain : float
        ``g_inf`` in [0, 1); the gains approach it monotonically from ``g_0``.
    n : int
        Number of gains.

    Returns
    -------
    list of float
    """
    if not 0.0 < first_gain < 1.0:
        raise ControllerParameterError(f"first Kalman gain must lie in (0, 1), got {first_gain!r}",
                                       source="ilc.schedule")
    lam = drift_ratio(steady_gain)
    out = []
    g = first_gain
    for _ in range(n):
        out.append(g)
        g = (g + lam) / (1.0 + g + lam)
    return out


@dataclass(frozen=True)
class GainSchedule:
    """How the learning gain changes over the trials.

    Attributes
    ----------
    kind : {"kalman", "constant"}
        "kalman": ``c_j = g_j / g_0`` with the Kalman gains of :func:`kalman_gains`
        (an averaging estimate of the repeating error); "constant": ``c_j = 1`` (the
        textbook law; the correction keeps ``g / (2 - g)`` of the non-repeating error).
    steady_gain : float
        ``g_inf`` in [0, 1): the gain the Kalman schedule settles at (0: a pure running
        mean, the learning slows down for ever). The default 0.05 corresponds to a drift of
        the repeating error of ``sqrt(lambda) = 5 %`` of the non-repeating standard deviation
        per trial; its steady noise cost is ``g / (2 - g) = 2.6 %`` of the non-repeating
        variance inside the Q band.
    """

    kind: Literal["kalman", "constant"] = "kalman"
    steady_gain: float = 0.05

    def __post_init__(self) -> None:
        if self.kind not in ("kalman", "constant"):
            raise ControllerParameterError(
                f"gain schedule must be 'kalman' or 'constant', got {self.kind!r}",
                source="ilc.schedule.kind")
        if not (math.isfinite(self.steady_gain) and 0.0 <= self.steady_gain < 1.0):
            raise ControllerParameterError(
                f"steady gain must lie in [0, 1), got {self.steady_gain!r}",
                source="ilc.schedule.steady_gain")

    def factor(self, first_gain: float, updates: int | None) -> float:
        """Factor ``c_j = g_j / g_0`` on the law's increment after ``updates`` updates.

        Parameters
        ----------
        first_gain : float
            ``g_0`` of the law, in (0, 1); a value >= 1 (an over-relaxed heuristic gain)
            is treated as 1 - 1e-9, i.e. a flat prior.
        updates : int or None
            Learning updates made so far (``j``); None: converged long ago (the factor
            of the steady gain, ``g_inf / g_0``).

        Returns
        -------
        float
            In (0, 1]; 1 for the constant schedule.
        """
        if self.kind == "constant":
            return 1.0
        g0 = min(first_gain, 1.0 - 1e-9)
        if self.steady_gain >= g0:
            return 1.0
        if updates is None:
            return self.steady_gain / g0
        return kalman_gains(g0, self.steady_gain, updates + 1)[-1] / g0
