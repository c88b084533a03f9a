"""Tracking metrics: the end-effector error from the twin's TRUE state, in mm.

For a trial with reference ``r_ref(t)`` and true end-effector position ``r(t)`` (both
shape (N, 3), axes LR, AP, CC, m), after dropping samples with ``t < t_settle``:

.. math::

    e_k = r(t_k) - r_{ref}(t_k),\\quad
    \\mathrm{RMS}_{3D} = \\sqrt{\\tfrac1N \\sum_k |e_k|^2},\\quad
    \\max_{3D} = \\max_k |e_k|,

and per axis the RMS and the maximum of ``|e_{k,i}|``. Sensor readings never enter here.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

AXES = ("LR", "AP", "CC")


@dataclass(frozen=True)
class TrackingMetrics:
    """RMS and maximum end-effector error of one trial, mm."""

    rms_mm: float
    max_mm: float
    rms_axis_mm: dict[str, float]
    max_axis_mm: dict[str, float]
    samples: int

    def as_dict(self) -> dict[str, object]:
        """Plain dict for JSON and CSV output."""
        d = asdict(self)
        del d["samples"]
        return d


def tracking_metrics(r_ref_m: np.ndarray, r_true_m: np.ndarray,
                     mask: np.ndarray | None = None) -> TrackingMetrics:
    """Error metrics of one trial.

    Parameters
    ----------
    r_ref_m, r_true_m : array, shape (N, 3), m
        Reference and true end-effector positions, axes (LR, AP, CC).
    mask : bool array, shape (N,), optional
        Samples that count (for instance ``t >= t_settle``); all when None.

    Returns
    -------
    TrackingMetrics
        In mm.
    """
    err = (np.asarray(r_true_m) - np.asarray(r_ref_m)) * 1e3
    if mask is not None:
        err = err[np.asarray(mask, dtype=bool)]
    if err.shape[0] == 0:
        raise ValueError("no samples left after the settling time")
    norm = np.sqrt(np.sum(err**2, axis=1))
    rms_axis = np.sqrt(np.mean(err**2, axis=0))
    max_axis = np.max(np.abs(err), axis=0)
    return TrackingMetrics(
        rms_mm=float(np.sqrt(np.mean(norm**2))),
        max_mm=float(np.max(norm)),
        rms_axis_mm={a: float(v) for a, v in zip(AXES, rms_axis, strict=True)},
        max_axis_mm={a: float(v) for a, v in zip(AXES, max_axis, strict=True)},
        samples=int(err.shape[0]),
    )


#: Trials whose common error :func:`repeatable_rms_mm` measures: the last three.
REPEATABLE_TRIALS = 3


def repeatable_rms_mm(errors_mm: np.ndarray) -> float:
    r"""3D RMS of the part of the error common to ``K`` trials of a periodic motion, mm.

    With the errors :math:`e_{k}(t_i)` (trial ``k`` of ``K``, sample ``i`` of ``N``, 3D),
    their mean :math:`\bar e(t_i)` and sample variance summed over the axes
    :math:`s^2(t_i) = \frac{1}{K - 1} \sum_k |e_k(t_i) - \bar e(t_i)|^2`:

    .. math::

        \mathrm{RMS}_{rep} = \sqrt{\max\left(0, \frac1N \sum_i
            \left(|\bar e(t_i)|^2 - \frac{s^2(t_i)}{K}\right)\right)}.

    The mean of ``K`` trials still carries :math:`1/K` of the non-repeating part's
    variance; subtracting :math:`s^2/K` removes that bias (an unbiased estimate of
    :math:`|e_{rep}|^2` when the non-repeating parts are independent from trial to trial),
    so noise alone gives about 0, not :math:`\sigma/\sqrt K`.

    Parameters
    ----------
    errors_mm : array, shape (K, N, 3), K >= 2, the scored errors of K trials sampled at
        the same phase of the period, mm

    Returns
    -------
    float, mm
    """
    e = np.asarray(errors_mm, dtype=float)
    if e.ndim != 3 or e.shape[0] < 2 or e.shape[2] != 3 or e.shape[1] == 0:
        raise ValueError(f"errors must have shape (K >= 2, N >= 1, 3), got {e.shape}")
    k = e.shape[0]
    mean = e.mean(axis=0)
    s2 = np.sum(np.var(e, axis=0, ddof=1), axis=1)
    energy = np.mean(np.sum(mean**2, axis=1) - s2 / k)
    return float(np.sqrt(max(0.0, energy)))
