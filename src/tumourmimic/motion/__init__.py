"""Breathing motion of the tumour mimic's end effector, in mm, with derivatives to jerk.

The currency is the flag ``flag_mm[j, i, k]``: derivative j (position, velocity,
acceleration, jerk) at sample i on axis ``AXES[k]`` (LR, AP, CC).

- :mod:`~tumourmimic.motion.trajectory`: :class:`Motion` (evaluate anywhere, sample),
  :class:`MotionSamples`, :class:`Segment`, :data:`AXES`.
- :mod:`~tumourmimic.motion.models`: :class:`SeppenwooldeModel`, :class:`Waveform`,
  :func:`make_model`.
- :mod:`~tumourmimic.motion.traces`: :func:`load_trace` (CSV/TSV, IntERAct, Varian RPM),
  :class:`Trace` (quintic spline), :func:`write_samples_csv`.
- :mod:`~tumourmimic.motion.ramps`: :class:`Ramped`, :func:`prepare_run`.
- :mod:`~tumourmimic.motion.feasibility`: :func:`check_feasibility`,
  :class:`FeasibilityLimits`, :class:`FeasibilityReport`.

The plot lives in :mod:`tumourmimic.motion.plot` (imported on demand: it loads
matplotlib).
"""

from tumourmimic.motion.feasibility import (
    FeasibilityLimits,
    FeasibilityReport,
    Violation,
    check_feasibility,
)
from tumourmimic.motion.models import (
    MODEL_NAMES,
    SeppenwooldeModel,
    Waveform,
    make_model,
    unit_waveform,
)
from tumourmimic.motion.ramps import Ramped, prepare_run
from tumourmimic.motion.traces import Trace, load_trace, parse_axis_map, write_samples_csv
from tumourmimic.motion.trajectory import AXES, AXIS_INDEX, Motion, MotionSamples, Segment

__all__ = [
    "AXES",
    "AXIS_INDEX",
    "MODEL_NAMES",
    "FeasibilityLimits",
    "FeasibilityReport",
    "Motion",
    "MotionSamples",
    "Ramped",
    "Segment",
    "SeppenwooldeModel",
    "Trace",
    "Violation",
    "Waveform",
    "check_feasibility",
    "load_trace",
    "make_model",
    "parse_axis_map",
    "prepare_run",
    "unit_waveform",
    "write_samples_csv",
]
