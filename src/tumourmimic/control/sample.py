r"""One control sample, compiled: readings -> controller step -> supervisor -> valve inputs.

Every loop that runs a compiled controller (the offline loop against the twin,
:mod:`tumourmimic.experiment.closed_loop`, and the wall-clock loop against an I/O box,
:mod:`tumourmimic.realtime.loop`) takes its samples from :func:`control_sample`, so the
two do the same arithmetic in the same order, bit for bit. Per sample ``k`` at time
``t_k``:

.. code-block:: text

    record the readings y_k
    tripped:  u_k = 0 (the safe state; the controller is no longer called)
    else:     u_k = controller step(y_k, ref_k)            # cascaded or PID kernel
              supervisor step(y_k, x_d,k, u_k)             # may trip: u_k = 0
    record u_k and the controller's diagnostics

Public API
----------
- :data:`CONTROLLER_KINDS`: controller name -> the ``kind`` code of the kernels here.
- :func:`controller_step` ``(kind, state, params, table, sensors, ref, u, diag)`` and
  :func:`controller_reset` ``(kind, state, params, table, sensors)``: the kernel of
  ``kind``.
- :func:`control_sample` (see its docstring); inlined into the compiled loops, callable
  from Python too (one sample at a time, as the wall-clock loop does).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from tumourmimic._kernel_cache import guard_kernel_cache
from tumourmimic.control import _kernels as ck
from tumourmimic.control import supervisor as sv
from tumourmimic.rig import ports
from tumourmimic.rig.ports import N_SENSORS, N_VALVE_INPUTS

__all__ = ["CONTROLLER_KINDS", "control_sample", "controller_reset", "controller_step"]

#: Controller name -> ``kind`` of :func:`controller_step` and :func:`control_sample`.
CONTROLLER_KINDS = {"cascaded": 0, "pid": 1}


@nb.njit(cache=True, _nrt=False)
def controller_step(kind: int, state: np.ndarray, params: np.ndarray, table: np.ndarray,
                    sensors: np.ndarray, ref: np.ndarray, u: np.ndarray,
                    diag: np.ndarray) -> None:
    """The step kernel of controller ``kind``: readings (9,), reference (4, 3) -> ``u`` (6,)."""
    if kind == 0:
        ck.cascaded_step(state, params, table, sensors, ref, u, diag)
    else:
        ck.pid_step(state, params, table, sensors, ref, u, diag)


@nb.njit(cache=True, _nrt=False)
def controller_reset(kind: int, state: np.ndarray, params: np.ndarray, table: np.ndarray,
                     sensors: np.ndarray) -> None:
    """The reset kernel of controller ``kind``: at rest at the readings ``sensors`` (9,)."""
    if kind == 0:
        ck.cascaded_reset(state, params, table, sensors)
    else:
        ck.pid_reset(state, params, table, sensors)


@nb.njit(cache=True, inline="always", _nrt=False)
def control_sample(kind: int, ctrl_state: np.ndarray, ctrl_params: np.ndarray,
                   table: np.ndarray, supervise: bool, sv_state: np.ndarray,
                   sv_params: np.ndarray, t: float, tripped: bool, sensors: np.ndarray,
                   ref: np.ndarray, u: np.ndarray, diag: np.ndarray, row: int,
                   sensors_out: np.ndarray, u_out: np.ndarray, diag_out: np.ndarray) -> bool:
    """One control sample at time ``t`` (s); returns whether the loop is tripped after it.

    Parameters
    ----------
    kind : int, :data:`CONTROLLER_KINDS`
    ctrl_state, ctrl_params, table : the controller's arrays (state advanced in place)
    supervise : bool, run the supervisor after the controller step
    sv_state, sv_params : the supervisor's state (advanced in place) and parameters
    t : float, s, time of the sample
    tripped : bool, the loop is in the safe state already (a trip or a latched e-stop)
    sensors : (9,) readings of this sample (port layout)
    ref : (4, 3) reference flag of this sample (m, m/s, m/s^2, m/s^3; cylinders 1-3)
    u : (6,) receives the valve inputs (0, closed, when tripped)
    diag : (N_DIAG,) the controller's diagnostics, written by its step (kept when tripped)
    row : int, the row of the records this sample writes
    sensors_out, u_out, diag_out : (M, 9), (M, 6), (M, N_DIAG) records
    """
    for j in range(N_SENSORS):
        sensors_out[row, j] = sensors[j]
    if tripped:
        for j in range(N_VALVE_INPUTS):
            u[j] = 0.0
    else:
        controller_step(kind, ctrl_state, ctrl_params, table, sensors, ref, u, diag)
        if supervise:
            tripped = sv.supervisor_step(sv_state, sv_params, table, t, sensors, ref[0], u)
    for j in range(N_VALVE_INPUTS):
        u_out[row, j] = u[j]
    for j in range(ck.N_DIAG):
        diag_out[row, j] = diag[j]
    return tripped


guard_kernel_cache(__name__, ck, sv, ports)
