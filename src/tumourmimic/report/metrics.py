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
