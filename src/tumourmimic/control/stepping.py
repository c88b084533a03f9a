"""The Python face shared by the compiled controllers (cascaded and PID).

A controller is a numba step kernel over arrays (state, parameter vector, table) plus a
reset kernel; this mixin calls them from Python with checked arguments. Compiled loops
(:mod:`tumourmimic.experiment.closed_loop`) call the kernels directly instead.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tumourmimic.rig.params import N_CYLINDERS
from tumourmimic.rig.ports import N_SENSORS


class KernelStepping:
    """``reset(sensors)`` and ``step(sensors, ref) -> u6`` around ``kernel``/``reset_kernel``.

    The class using it provides ``kernel``, ``reset_kernel``, ``state``, ``param_vector``,
    ``table``, ``diag`` and ``_u`` (6,).
    """

    kernel: Any
    reset_kernel: Any
    state: np.ndarray
    param_vector: np.ndarray
    table: np.ndarray
    diag: np.ndarray
    _u: np.ndarray

    def reset(self, sensors: np.ndarray) -> None:
        """Start at rest at the measured state (the reset kernel's docstring says how)."""
        self.reset_kernel(self.state, self.param_vector, self.table, sensor_vector(sensors))

    def step(self, sensors: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """One control sample: sensors (9,) and reference flag (4, 3) -> valve inputs (6,)."""
        ref = np.ascontiguousarray(ref, dtype=np.float64)
        if ref.shape != (4, N_CYLINDERS):
            raise ValueError(f"ref must have shape (4, 3), got {ref.shape}")
        self.kernel(self.state, self.param_vector, self.table, sensor_vector(sensors), ref,
                    self._u, self.diag)
        return self._u.copy()


def sensor_vector(sensors: np.ndarray) -> np.ndarray:
    """The readings as a contiguous float64 vector of shape (9,), or a ValueError."""
    s = np.ascontiguousarray(sensors, dtype=np.float64)
    if s.shape != (N_SENSORS,):
        raise ValueError(f"sensors must have shape ({N_SENSORS},), got {s.shape}")
    return s
