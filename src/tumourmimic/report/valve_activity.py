r"""Valve activity: how hard a controller drives its proportional valves.

For the valve inputs :math:`u_{k,j}` (sample ``k`` at the control rate :math:`1/T`, valve
``j``, in [-1, 1]) three figures per valve:

- mean absolute increment per sample (the spool travel the command asks for, per sample)

  .. math::

      \overline{|\Delta u|}_j = \frac{1}{N - 1} \sum_{k=1}^{N-1} |u_{k,j} - u_{k-1,j}|;

- full-range reversals per second: with the open side
  :math:`\sigma_{k,j} = \mathrm{sign}(u_{k,j})` where :math:`|u_{k,j}| > d` and 0 inside
  the dead zone ``d``, a reversal is a change of the last non-zero :math:`\sigma` (from
  supply open to exhaust open or back, however many samples it spent inside the dead
  zone in between), and

  .. math::

      R_j = \frac{\#\{\text{reversals of valve } j\}}{N T};

- RMS of the input above a cut-off :math:`f_c` (default 20 Hz, far above breathing and
  its harmonics, inside the spool's band): with the DFT :math:`U_{m,j}` of
  :math:`u_{k,j} - \bar u_j`,

  .. math::

      u_{hf,j} = \sqrt{\frac{1}{N^2}\sum_{|f_m| > f_c} |U_{m,j}|^2}
      \quad\text{(Parseval: the RMS of the high-passed signal).}

:data:`DEFAULT_LIMIT` is the older mean-increment limit of the searches in
:mod:`tumourmimic.control.tuning`: :math:`\max_j \overline{|\Delta u|}_j` at most 0.02
per sample at 1 kHz.

The valve-duty budget (:class:`~tumourmimic.rig.params.ValveBudget`, the rig file's
``[valve_budget]``) bounds the worst valve:
:math:`\max_j u_{hf,j} \le u_{hf,max}` (0.15 above 20 Hz) and
:math:`\max_j R_j \le R_{max}` (50 full reversals per second); :func:`budget_check`
reports both and whether the run is ``within_budget``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tumourmimic.rig.params import ValveBudget

__all__ = ["DEFAULT_LIMIT", "ValveActivity", "budget_check", "valve_activity"]

#: Limit on the largest per-valve mean ``|u_k - u_{k-1}|`` at 1 kHz (see
#: :func:`tumourmimic.control.tuning.activity_penalised`).
DEFAULT_LIMIT = 0.02


@dataclass(frozen=True)
class ValveActivity:
    """Activity figures of each valve (module docstring).

    Attributes
    ----------
    mean_abs_du : ndarray, shape (V,), mean ``|u_k - u_{k-1}|`` per sample
    reversals_per_s : ndarray, shape (V,), full-range reversals per second
    hf_rms : ndarray, shape (V,), RMS of ``u`` above the cut-off
    cutoff_hz : float
    dead_zone : float
    """

    mean_abs_du: np.ndarray
    reversals_per_s: np.ndarray
    hf_rms: np.ndarray
    cutoff_hz: float
    dead_zone: float

    @property
    def worst_mean_abs_du(self) -> float:
        """The largest ``mean_abs_du`` over the valves (what the limit applies to)."""
        return float(np.max(self.mean_abs_du))

    def summary(self) -> dict[str, float]:
        """Worst valve of each figure, for JSON and tables."""
        return {"mean_abs_du": self.worst_mean_abs_du,
                "reversals_per_s": float(np.max(self.reversals_per_s)),
                "hf_rms": float(np.max(self.hf_rms))}


def valve_activity(u: np.ndarray, dt_s: float, *, dead_zone: float = 0.05,
                   cutoff_hz: float = 20.0) -> ValveActivity:
    """Valve activity of the inputs ``u`` (N, V) sampled every ``dt_s``.

    Parameters
    ----------
    u : ndarray, shape (N,) or (N, V), valve inputs, N >= 2
    dt_s : float, s, sample time ``T``
    dead_zone : float, ``d``: inputs with ``|u| <= d`` open neither side
    cutoff_hz : float, Hz, ``f_c`` of the high-frequency RMS

    Returns
    -------
    ValveActivity

    Raises
    ------
    ValueError
        Fewer than two samples, a non-positive ``dt_s`` or non-finite inputs.
    """
    a = np.asarray(u, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] < 2:
        raise ValueError(f"u must have shape (N, V) with N >= 2, got {np.shape(u)}")
    if not dt_s > 0.0:
        raise ValueError(f"dt_s must be positive, got {dt_s}")
    if not np.all(np.isfinite(a)):
        raise ValueError("u must be finite")
    n = a.shape[0]
    mean_du = np.mean(np.abs(np.diff(a, axis=0)), axis=0)
    side = np.where(np.abs(a) > dead_zone, np.sign(a), 0.0)
    reversals = np.zeros(a.shape[1])
    for j in range(a.shape[1]):
        s = side[:, j]
        s = s[s != 0.0]
        reversals[j] = np.count_nonzero(s[1:] != s[:-1])
    spec = np.fft.rfft(a - a.mean(axis=0), axis=0)
    f = np.fft.rfftfreq(n, dt_s)
    w = np.where(f > cutoff_hz, 2.0, 0.0)
    w[f == 0.0] = 0.0
    if n % 2 == 0:
        w[-1] = np.where(f[-1] > cutoff_hz, 1.0, 0.0)  # Nyquist bin counted once
    hf = np.sqrt(np.sum(w[:, None] * np.abs(spec) ** 2, axis=0)) / n
    return ValveActivity(mean_abs_du=mean_du, reversals_per_s=reversals / (n * dt_s),
                         hf_rms=hf, cutoff_hz=float(cutoff_hz), dead_zone=float(dead_zone))


def budget_check(activity: ValveActivity, budget: ValveBudget) -> dict[str, Any]:
    """The worst valve's figures next to the budget's limits, and ``within_budget``.

    ``activity`` must have been computed with the budget's cut-off
    (``valve_activity(..., cutoff_hz=budget.hf_cutoff_hz)``).

    Returns
    -------
    dict
        ``mean_abs_du``, ``reversals_per_s``, ``hf_rms`` (worst valve each),
        ``hf_cutoff_hz``, ``hf_rms_max``, ``reversals_per_s_max`` and ``within_budget``
        (both figures at or below their limits).
    """
    if not np.isclose(activity.cutoff_hz, budget.hf_cutoff_hz):
        raise ValueError(f"activity computed above {activity.cutoff_hz:g} Hz, the budget "
                         f"counts above {budget.hf_cutoff_hz:g} Hz")
    worst = activity.summary()
    ok = (worst["hf_rms"] <= budget.hf_rms_max
          and worst["reversals_per_s"] <= budget.reversals_per_s_max)
    return {**worst, "hf_cutoff_hz": float(budget.hf_cutoff_hz),
            "hf_rms_max": float(budget.hf_rms_max),
            "reversals_per_s_max": float(budget.reversals_per_s_max),
            "within_budget": bool(ok)}
