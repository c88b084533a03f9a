"""Strict JSON out: no NaN or Infinity (they are not JSON), numpy scalars as numbers."""

from __future__ import annotations

import json
import math
import sys
from typing import Any


def jsonable(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (strict JSON has no NaN)."""
    # A numpy value can exist only once numpy is imported; this module does not import it,
    # so that a command's start-up (and ``--help``) does not pay for numpy.
    return _jsonable(value, sys.modules.get("numpy"))


def _jsonable(value: Any, np: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v, np) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v, np) for v in value]
    if np is None:
        if isinstance(value, float):
            return float(value) if math.isfinite(value) else None
        return value
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist(), np)
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def dumps(value: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`jsonable` ``(value)``, refusing NaN and Infinity."""
    return json.dumps(jsonable(value), allow_nan=False, **kwargs)
