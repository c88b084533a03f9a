"""Iterative learning control per cylinder axis (never imports the twin).

The learning works on what the controller measures: per trial and axis the reference
``x_ref`` (N,), the measured position ``x_meas`` (N,) and the sample time ``dt``. It
returns a correction flag ``(Delta, Delta', Delta'', Delta''')`` that the runner adds to
the reference flag: ``x_d = x_ref + Delta``.

- :mod:`~tumourmimic.learning.filters`      zero-phase Q filter, smooth derivative flags,
  blend and fade windows
- :mod:`~tumourmimic.learning.heuristic`    ``Delta+ = Q(Delta + gamma q^kappa e)``, delay
  estimate for kappa
- :mod:`~tumourmimic.learning.lifted`       lifted model ``G`` of an axis, FIR identification
- :mod:`~tumourmimic.learning.norm_optimal` norm-optimal update over ``G``
- :mod:`~tumourmimic.learning.schedule`     learning gain over the trials (Kalman gain of an
  averaging estimate of the repeating error)
- :mod:`~tumourmimic.learning.guard`        rollback on growing error, correction bounds
- :mod:`~tumourmimic.learning.session`      per-axis and 3-axis learners (trial bookkeeping,
  continuous periodic operation); start here
- :mod:`~tumourmimic.learning.storage`      save/load a converged correction with metadata
"""

from __future__ import annotations

from tumourmimic.learning.filters import (
    N_FLAG,
    QFilter,
    blend_flags,
    butterworth_sos,
    correction_flag,
    default_knot_spacing,
    fade_flag,
    periodic_flag,
    spline_flag,
)
from tumourmimic.learning.guard import Guard, GuardSettings, LearningEvent, bound_scale
from tumourmimic.learning.heuristic import (
    DelayEstimate,
    HeuristicILC,
    estimate_delay,
    heuristic_rate_spectrum,
    heuristic_update,
    lead_matrix,
    phase_lead,
)
from tumourmimic.learning.lifted import FirFit, LiftedModel, identify_fir
from tumourmimic.learning.norm_optimal import (
    NormOptimalILC,
    NormOptimalWeights,
    norm_optimal_rate_spectrum,
)
from tumourmimic.learning.schedule import GainSchedule, kalman_gains
from tumourmimic.learning.session import (
    ALGORITHMS,
    RIG_Q_CUTOFFS_HZ,
    AxisLearner,
    ILCLearner,
    ILCSettings,
)
from tumourmimic.learning.storage import (
    CorrectionMetadata,
    StoredCorrection,
    content_hash,
    load_correction,
    read_correction,
    save_correction,
)

__all__ = [
    "ALGORITHMS",
    "N_FLAG",
    "RIG_Q_CUTOFFS_HZ",
    "AxisLearner",
    "CorrectionMetadata",
    "DelayEstimate",
    "FirFit",
    "GainSchedule",
    "Guard",
    "GuardSettings",
    "HeuristicILC",
    "ILCLearner",
    "ILCSettings",
    "LearningEvent",
    "LiftedModel",
    "NormOptimalILC",
    "NormOptimalWeights",
    "QFilter",
    "StoredCorrection",
    "blend_flags",
    "bound_scale",
    "butterworth_sos",
    "content_hash",
    "correction_flag",
    "default_knot_spacing",
    "estimate_delay",
    "fade_flag",
    "heuristic_rate_spectrum",
    "heuristic_update",
    "identify_fir",
    "kalman_gains",
    "lead_matrix",
    "load_correction",
    "norm_optimal_rate_spectrum",
    "periodic_flag",
    "phase_lead",
    "read_correction",
    "save_correction",
    "spline_flag",
]
