"""The default tolerances and pass rate of the QA record (:mod:`tumourmimic.report.qa`).

Kept apart from the record itself, which needs matplotlib and h5py, so that the command
line can show them in ``tumourmimic report --help`` without importing either.
"""

from __future__ import annotations

#: Distance tolerance of the gamma-style test, mm.
DEFAULT_TOLERANCE_MM = 0.5
#: Time tolerance of the gamma-style test, ms.
DEFAULT_TOLERANCE_MS = 100.0
#: Required 3D gamma pass rate for PASS, percent (the customary 95 % of gamma tests).
DEFAULT_MIN_PASS_RATE = 95.0
