r"""The closed loop: a controller (control/) against the digital twin (twin/), compiled.

This module is where plant and controller meet (only experiment/ may import both). One
numba loop runs, per control sample ``k`` (``t_k = k T``, default ``T`` = 1 ms):

.. code-block:: text

    sensors_k = read_sensors(twin state at t_k)            # noise drawn up front, seeded
    u_k       = control_sample(sensors_k, ref[:, k, :])    # control.sample: controller
                                                           # and supervisor; (6,)
    twin state -> t_{k+1}: RK4 with u_k held              # twin._kernels.advance_work

so the valve inputs computed from the readings at ``t_k`` act over ``[t_k, t_k+1)`` (no
extra computation delay). The true state, the readings, the valve inputs and the
controller's diagnostics are recorded at every ``t_k``.

Public API
----------
- :class:`ClosedLoop` ``(true_params, controller, *, seed=0, sensor_noise=True,
  step_s=1e-4)``: twin and controller with persistent state; ``run(ref_flag)`` simulates
  a reference (continuing from where the last ``run`` stopped), ``restart(x_c0=None)``
  starts over at rest.
- :func:`simulate_closed_loop` ``(true_params, controller, ref_flag, *, seed=0,
  sensor_noise=True, x_c0=None)``: one run from rest, the common case.
- :func:`identification_plant` ``(true_params, *, seed=0, sensor_noise=True)``: the twin
  behind the :class:`~tumourmimic.control.identification.Plant` interface, and
  :func:`identify_on_twin` ``(true_params, nominal, *, seed=0)`` running the valve
  identification on it (what ``tumourmimic identify`` does).
- :func:`tune_on_twin` ``(kind, nominal, true_params, valve_map=None, ...)``: the
  documented gain search of :mod:`tumourmimic.control.tuning` on the default motion.

The reference is a cylinder flag ``ref_flag`` of shape (4, N, 3) (m, m/s, m/s^2, m/s^3;
cylinders 1, 2, 3) at the controller's rate, e.g. from
:func:`tumourmimic.rig.kinematics.cylinder_flag_from_end_effector`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numba as nb
import numpy as np

from tumourmimic._kernel_cache import guard_kernel_cache
from tumourmimic.control import _kernels as ck
from tumourmimic.control import sample as cs
from tumourmimic.control import supervisor as sv
from tumourmimic.control import tuning
from tumourmimic.control.cascaded import D_F_U, D_P_D, CascadedController
from tumourmimic.control.identification import (
    IdentificationResult,
    IdentificationSettings,
    identify_valves,
)
from tumourmimic.control.parameters import ControllerParams, load_controller_params
from tumourmimic.control.pid import PIDController
from tumourmimic.control.valve_map import ValveMap
from tumourmimic.errors import ControllerParameterError
from tumourmimic.rig import kinematics, ports
from tumourmimic.rig.params import N_CYLINDERS, Geometry, RigParams
from tumourmimic.rig.ports import N_SENSORS, N_VALVE_INPUTS
from tumourmimic.twin import _kernels as tk
from tumourmimic.twin import faults as fl
from tumourmimic.twin.faults import FaultSpec
from tumourmimic.twin.model import equilibrium_state
from tumourmimic.twin.plant import DEFAULT_STEP_S, Twin

_N_NOISE = 7
#: How long the twin keeps running in the safe state after a supervisor trip, s.
DEFAULT_HOLD_S = 0.5
_NOISE_BLOCK = 1024  # same block structure as the Twin's noise stream


class CompiledController(Protocol):
    """What the compiled loop needs from a controller (cascaded or PID).

    ``name`` selects the compiled step ("cascaded" or "pid"); the arrays are the
    controller's own (its state is advanced in place).
    """

    name: str
    state: np.ndarray
    param_vector: np.ndarray
    table: np.ndarray
    dt_s: float


@dataclass(frozen=True)
class ClosedLoopResult:
    """Time series of one closed-loop run, sampled at the control rate.

    Attributes
    ----------
    t_s : (N,), s, from the start of this run
    x_ref : (N, 3), m, reference cylinder positions
    x_true : (N, 3), m, true cylinder positions (twin state)
    x_meas : (N, 3), m, measured cylinder positions (``T1^-1`` of the encoder angles, the
        position sensor)
    r_ref : (N, 3), m, reference end effector (LR, AP, CC) from the home pose (forward
        kinematics of ``x_ref``)
    r_true : (N, 3), m, true end effector
    r_meas : (N, 3), m, end effector from the measured cylinder positions
    p_true : (N, 6), Pa, true chamber pressures, valve order (1A, 1B, 2A, ...)
    p_meas : (N, 6), Pa, measured chamber pressures
    p_des : (N, 6), Pa, desired pressures of the controller (the measured ones for the PID)
    u : (N, 6), valve inputs applied over ``[t_k, t_k+1)``
    f_u_hat : (N, 3), N, estimated lumped disturbance (zeros for the PID)
    diag : (N, N_DIAG), the controller's whole diagnostics vector
    v_true : (N, 3), m/s, true piston velocities (twin state)
    tripped_at : int or None, index of the sample at which the supervisor tripped (the
        valve inputs are the safe state from there on, and ``x_ref`` holds the frozen
        reference); None when it did not trip in this run. A tripped run returns only
        the samples simulated up to the end of the safe-state hold.
    """

    t_s: np.ndarray
    x_ref: np.ndarray
    x_true: np.ndarray
    x_meas: np.ndarray
    r_true: np.ndarray
    p_true: np.ndarray
    p_meas: np.ndarray
    p_des: np.ndarray
    u: np.ndarray
    f_u_hat: np.ndarray
    diag: np.ndarray
    v_true: np.ndarray | None = None
    tripped_at: int | None = None
    geometry: Geometry | None = field(default=None, repr=False)

    # r_ref and r_meas are mapped from x_ref and x_meas only when asked for: the runner
    # judges on r_true and its own reference, so most runs never need them.
    @functools.cached_property
    def r_ref(self) -> np.ndarray:
        """(N, 3), m: end effector of the reference cylinder positions (forward kinematics)."""
        return kinematics.end_effector_from_cylinders(self.x_ref, self._geometry())

    @functools.cached_property
    def r_meas(self) -> np.ndarray:
        """(N, 3), m: end effector of the measured cylinder positions."""
        return kinematics.end_effector_from_cylinders(self.x_meas, self._geometry())

    def _geometry(self) -> Geometry:
        if self.geometry is None:
            raise ValueError("this result carries no geometry to map positions with")
        return self.geometry

    def error_mm(self, settle_s: float = 0.0) -> np.ndarray:
        """3D end-effector error ``|r_true - r_ref|`` in mm for ``t >= settle_s``, shape (M,)."""
        keep = self.t_s >= settle_s
        return np.linalg.norm(self.r_true[keep] - self.r_ref[keep], axis=1) * 1e3

    def rms_max_mm(self, settle_s: float = 0.0) -> tuple[float, float]:
        """3D RMS and maximum end-effector error (true state), mm, after ``settle_s``."""
        e = self.error_mm(settle_s)
        return float(np.sqrt(np.mean(e * e))), float(np.max(e))


@nb.njit(cache=True, _nrt=False)
def _run(kind, ctrl_state, ctrl_params, table, twin_state, base_params, twin_params, faults,
         sv_on, sv_state, sv_params, t0, dt, n_sub, noise, ref, k_start, k_stop, hold_left,
         contact, x_true, v_true, p_true, sensors_out, u_out, diag_out, work, scratch):
    # ref: (N, 4, 3) contiguous; noise: (N + 1, 7); every output has N rows. Runs samples
    # k_start <= k < k_stop and returns the index after the last one done: k_stop, or
    # less when the supervisor tripped (or an e-stop was latched into its state) and the
    # safe state has been held for ``hold_left`` samples. A call with k_start > 0 resumes
    # exactly where the call that stopped at k_start left off (the readings and valve
    # inputs of sample k_start live on in ``scratch``), so a run split into chunks gives
    # the same numbers, bit for bit, as one call; sample times are always t0 + k dt.
    # ``contact`` (2, 3): row 0 piston in contact with a stop (1.0), row 1 the highest
    # speed at the start of a contact, m/s (-1: none), both updated at every twin step.
    # ``work`` (5, 3, NSTATE) and ``scratch`` (5, >= 21) are caller-owned: the loop
    # allocates nothing and runs without the numba runtime (no reference counting of
    # the array views it hands to the kernels).
    sensors = scratch[0, :N_SENSORS]
    u = scratch[1, :N_VALVE_INPUTS]
    u_valve = scratch[2, :N_VALVE_INPUTS]
    diag = scratch[3, :ck.N_DIAG]
    v_before = scratch[4, :N_CYLINDERS]
    # tripped: a supervisor trip, or an e-stop latched into the supervisor's state
    tripped = sv_state[sv.S_TRIPPED] != 0.0
    if k_start == 0:
        u[:] = 0.0
        u_valve[:] = 0.0
        diag[:] = 0.0
        tk.read_sensors(twin_state, twin_params, noise[0], sensors)
        fl.apply_sensor_faults(faults, t0, twin_params, sensors)
    for k in range(k_start, k_stop):
        t = t0 + k * dt
        for i in range(N_CYLINDERS):
            x_true[k, i] = twin_state[i, tk.X]
            v_true[k, i] = twin_state[i, tk.V]
            p_true[k, 2 * i] = twin_state[i, tk.P_A]
            p_true[k, 2 * i + 1] = twin_state[i, tk.P_B]
        tripped = cs.control_sample(kind, ctrl_state, ctrl_params, table, sv_on, sv_state,
                                    sv_params, t, tripped, sensors, ref[k], u, diag, k,
                                    sensors_out, u_out, diag_out)
        fl.apply_param_faults(faults, t, base_params, twin_params)
        fl.apply_valve_faults(faults, t, u, u_valve)
        tk.advance_contacts(twin_state, u_valve, twin_params, dt, n_sub, work, v_before,
                            contact)
        tk.read_sensors(twin_state, twin_params, noise[k + 1], sensors)
        fl.apply_sensor_faults(faults, t + dt, twin_params, sensors)
        if tripped:
            hold_left -= 1
            if hold_left <= 0:
                return k + 1
    return k_stop


@nb.njit(cache=True)
def _reset(kind, ctrl_state, ctrl_params, table, twin_state, twin_params, noise0, sensors):
    tk.read_sensors(twin_state, twin_params, noise0, sensors)
    cs.controller_reset(kind, ctrl_state, ctrl_params, table, sensors)


guard_kernel_cache(__name__, tk, ck, fl, sv, ports, cs)


class ClosedLoop:
    """Twin and controller with persistent state, for one or several consecutive runs.

    Parameters
    ----------
    true_params : RigParams
        The twin's true rig (e.g. ``apply_mismatch(nominal, ParameterMismatch(), seed)``).
    controller : CascadedController or PIDController
        Built from the NOMINAL rig; its state is reset by :meth:`restart`.
    seed : int
        Seed of the sensor noise.
    sensor_noise : bool
    step_s : float, s
        RK4 step of the twin.
    nominal : RigParams, optional
        The controller's nominal rig; needed when ``supervise`` is on (the supervisor's
        limits come from it, never from the twin's true rig).
    supervise : bool
        Run the safety supervisor (:mod:`tumourmimic.control.supervisor`) after every
        controller step. On a trip the loop stops calling the controller, holds the safe
        state (all valves closed, reference frozen) for ``hold_s`` and returns.
    faults : sequence of FaultSpec
        Faults injected into the twin (:mod:`tumourmimic.twin.faults`), onsets in s from
        the last :meth:`restart`.
    hold_s : float, s
        How long the twin keeps running in the safe state after a trip.
    """

    def __init__(self, true_params: RigParams, controller: CompiledController, *,
                 seed: int = 0, sensor_noise: bool = True, step_s: float = DEFAULT_STEP_S,
                 nominal: RigParams | None = None, supervise: bool = False,
                 faults: Sequence[FaultSpec] = (), hold_s: float = DEFAULT_HOLD_S):
        if supervise and nominal is None:
            raise ValueError("the supervisor needs the nominal rig")
        self.true_params = true_params
        self.controller = controller
        self.dt_s = float(controller.dt_s)
        n_sub = round(self.dt_s / step_s)
        if n_sub < 1 or abs(n_sub * step_s - self.dt_s) > 1e-9 * self.dt_s:
            raise ControllerParameterError(
                f"the control period {self.dt_s * 1e3:g} ms must be a whole number of twin "
                f"steps ({step_s * 1e3:g} ms)", source="rates.control_rate_hz")
        self._n_sub = int(n_sub)
        if controller.name not in cs.CONTROLLER_KINDS:
            raise ControllerParameterError(f"unknown controller {controller.name!r}",
                                           source="controller")
        self._kind = cs.CONTROLLER_KINDS[controller.name]
        self._twin_base = tk.pack_params(true_params)
        self._twin_params = self._twin_base.copy()
        self.faults = tuple(faults)
        self._fault_table = fl.pack_faults(self.faults)
        self.supervise = bool(supervise)
        self._sv_params = (sv.pack_supervisor_params(nominal, self.dt_s) if nominal is not None
                           else np.zeros(sv.NSPARAM))
        self.supervisor_state = sv.new_supervisor_state()
        self._hold_samples = max(1, round(hold_s / self.dt_s))
        self._hold_left = self._hold_samples
        #: (2, 3): piston at a stop (1.0) and the highest speed at the start of a stop
        #: contact, m/s (-1: none) since the last restart.
        self.stop_contact = np.zeros((2, N_CYLINDERS))
        self._rng = np.random.default_rng(seed)
        self._sensor_noise = bool(sensor_noise)
        self._pending_noise: np.ndarray | None = None
        self._estop_pending = False
        self._buffer = np.empty((0, _N_NOISE))
        self.twin_state = np.zeros((N_CYLINDERS, tk.NSTATE))
        self._work = np.empty((5, N_CYLINDERS, tk.NSTATE))
        self._scratch = np.empty((5, max(N_SENSORS, N_VALVE_INPUTS, ck.N_DIAG)))
        self.time_s = 0.0
        self.restart()

    def _noise(self, rows: int) -> np.ndarray:
        # One continuous stream, drawn in blocks like the Twin's, so that consecutive runs
        # see exactly the readings one long run would.
        if not self._sensor_noise:
            return np.zeros((rows, _N_NOISE))
        missing = rows - self._buffer.shape[0]
        if missing > 0:
            blocks = -(-missing // _NOISE_BLOCK)
            fresh = self._rng.standard_normal((blocks * _NOISE_BLOCK, _N_NOISE))
            self._buffer = np.concatenate((self._buffer, fresh))
        out, self._buffer = self._buffer[:rows], self._buffer[rows:]
        return out

    def restart(self, x_c0: np.ndarray | None = None) -> None:
        """Start over at rest at ``x_c0`` (m, default home), pressures balancing the load.

        The controller is reset on the readings at that state.
        """
        self.twin_state[:] = equilibrium_state(self.true_params, x_c0)
        self._twin_params[:] = self._twin_base
        self._fault_table = fl.pack_faults(self.faults)
        first = self._noise(1)
        c = self.controller
        sensors = np.empty(N_SENSORS)
        _reset(self._kind, c.state, c.param_vector, c.table, self.twin_state,
               self._twin_params, first[0], sensors)
        sv.supervisor_reset(self.supervisor_state, self._sv_params, sensors)
        self._hold_left = self._hold_samples
        self._estop_pending = False
        self._frozen = np.zeros((4, 1, N_CYLINDERS))
        self.stop_contact[0] = 0.0
        self.stop_contact[1] = -1.0
        self._pending_noise = first[0]
        self.time_s = 0.0

    @property
    def tripped(self) -> bool:
        """True once the supervisor has tripped or :meth:`estop` latched (until :meth:`restart`)."""
        return self.supervisor_state[sv.S_TRIPPED] != 0.0

    @property
    def hold_done(self) -> bool:
        """True when a trip's safe state has been held for the whole hold time."""
        return self.tripped and self._hold_left <= 0

    def trip_report(self) -> dict[str, object] | None:
        """The supervisor's latched trip (:func:`~tumourmimic.control.supervisor.describe_trip`)."""
        return sv.describe_trip(self.supervisor_state)

    def estop(self, t_s: float) -> None:
        """Latch the safe state (valves closed, reference frozen) from time ``t_s`` on.

        ``t_s`` in s since the last :meth:`restart`, a sample time (normally
        :attr:`time_s` or a chunk boundary inside :meth:`run`). Once latched the loop
        behaves as after a supervisor trip (code ``operator-stop``): the safe state is
        held for the hold time, then :meth:`run` returns.
        """
        sv.latch_operator_stop(self.supervisor_state, float(t_s))

    def run(self, ref_flag: np.ndarray, *, chunk_samples: int | None = None,
            on_chunk: Callable[[int, int, dict[str, np.ndarray]], bool] | None = None
            ) -> ClosedLoopResult:
        """Simulate the reference ``ref_flag`` (4, N, 3), continuing from the current state.

        With the supervisor on, a trip ends the run early: the safe state is held for the
        hold time (across consecutive calls if this reference ends first) and the result
        holds the samples up to there.

        Parameters
        ----------
        ref_flag : ndarray, shape (4, N, 3)
        chunk_samples : int, optional
            Run the compiled loop this many samples at a time (the last chunk may be
            shorter); the numbers are identical, bit for bit, to one call.
        on_chunk : callable, optional
            ``on_chunk(k0, k1, arrays) -> estop`` after each chunk (samples
            ``k0 <= k < k1`` of this run), in Python, so signal handlers and other
            threads get to run. ``arrays`` holds views of this run's buffers, valid
            rows ``k0:k1``: ``x_true``, ``v_true``, ``p_true`` (twin state), ``sensors``
            (readings), ``u`` (valve inputs) and ``x_d`` (the reference sent, (N, 3)).
            A true return latches the safe state at sample ``k1`` (:meth:`estop`).

        Returns
        -------
        ClosedLoopResult
            ``t_s`` counts from the start of this run.
        """
        ref = np.asarray(ref_flag, dtype=np.float64)
        if ref.ndim != 3 or ref.shape[0] != 4 or ref.shape[2] != N_CYLINDERS:
            raise ValueError(f"ref_flag must have shape (4, N, 3), got {ref.shape}")
        if not np.all(np.isfinite(ref)):
            raise ValueError("ref_flag must be finite")
        n = ref.shape[1]
        ref_k = np.ascontiguousarray(ref.transpose(1, 0, 2))
        noise = np.empty((n + 1, _N_NOISE))
        noise[0] = self._pending_noise
        noise[1:] = self._noise(n)
        x_true = np.empty((n, N_CYLINDERS))
        v_true = np.empty((n, N_CYLINDERS))
        p_true = np.empty((n, 2 * N_CYLINDERS))
        sensors = np.empty((n, N_SENSORS))
        u = np.empty((n, N_VALVE_INPUTS))
        diag = np.zeros((n, ck.N_DIAG))
        c = self.controller
        was_tripped = self.tripped
        if self._estop_pending:
            # requested at the very end of the last run: the safe state starts here
            self._estop_pending = False
            self.estop(self.time_s)
        step = n if chunk_samples is None else max(1, int(chunk_samples))
        views = {"x_true": x_true, "v_true": v_true, "p_true": p_true, "sensors": sensors,
                 "u": u, "x_d": ref[0]}
        done = k_trip = 0
        hold_left = self._hold_left
        while True:
            k0 = done
            k1 = min(n, k0 + step)
            done = _run(self._kind, c.state, c.param_vector, c.table, self.twin_state,
                        self._twin_base, self._twin_params, self._fault_table,
                        self.supervise, self.supervisor_state, self._sv_params, self.time_s,
                        self.dt_s, self._n_sub, noise, ref_k, k0, k1, hold_left,
                        self.stop_contact, x_true, v_true, p_true, sensors, u, diag,
                        self._work, self._scratch)
            if self.tripped:
                k_trip = 0 if was_tripped else round(
                    (self.supervisor_state[sv.S_T_TRIP] - self.time_s) / self.dt_s)
                hold_left -= done - max(k_trip, k0)
            if on_chunk is not None and done > k0 and on_chunk(k0, done, views):
                if done < n:
                    self.estop(self.time_s + done * self.dt_s)
                elif not self.tripped:
                    self._estop_pending = True
            if done >= n or (self.tripped and hold_left <= 0):
                break
        tripped_at = None
        if self.tripped:
            k_trip = 0 if was_tripped else round(
                (self.supervisor_state[sv.S_T_TRIP] - self.time_s) / self.dt_s)
            self._hold_left = hold_left
            tripped_at = None if was_tripped else k_trip
            ref = frozen_reference(ref, done, k_trip, self._frozen if was_tripped else None)
            self._frozen = ref[:, max(0, done - 1):done].copy()
            n = done
            x_true, v_true, p_true = x_true[:n], v_true[:n], p_true[:n]
            sensors, u, diag = sensors[:n], u[:n], diag[:n]
        else:
            self._frozen = ref[:, n - 1:n].copy()
        # unused noise rows go back to the stream's front
        if n < ref_k.shape[0]:
            self._buffer = np.concatenate((noise[n + 1:], self._buffer))
        self._pending_noise = noise[n]
        geometry = self.true_params.geometry
        self.time_s += n * self.dt_s
        return ClosedLoopResult(
            t_s=np.arange(n) * self.dt_s,
            x_ref=ref[0].copy(),
            x_true=x_true,
            x_meas=measured_positions(sensors, geometry),
            r_true=kinematics.end_effector_from_cylinders(x_true, geometry),
            p_true=p_true,
            p_meas=sensors[:, 3:].copy(),
            p_des=diag[:, D_P_D:D_P_D + 6].copy(),
            u=u,
            f_u_hat=diag[:, D_F_U:D_F_U + 3].copy(),
            diag=diag,
            v_true=v_true,
            tripped_at=tripped_at,
            geometry=geometry,
        )


def frozen_reference(ref: np.ndarray, n: int, k_trip: int,
                     frozen: np.ndarray | None = None) -> np.ndarray:
    """The reference a tripped run applied: ``ref[:, :n]`` held from sample ``k_trip`` on.

    From ``k_trip`` on the position is ``frozen[0]`` (default the reference at ``k_trip``,
    shape (4, 1, 3) like a flag column) and the derivatives are zero: the safe state
    freezes the reference. Returns a new array (4, n, 3).
    """
    if frozen is None:
        frozen = ref[:, k_trip:k_trip + 1, :].copy()
    out = ref[:, :n].copy()
    out[0, k_trip:] = frozen[0]
    out[1:, k_trip:] = 0.0
    return out


def measured_positions(sensors: np.ndarray, geometry: Geometry) -> np.ndarray:
    """Cylinder positions (N, 3), m, from readings (N, 9): ``T1^-1`` of the encoder angles
    (cylinders 1, 2) and the position sensor (cylinder 3)."""
    x_meas = kinematics.t1_inverse(sensors[:, :3].copy(), geometry)
    x_meas[:, 2] = sensors[:, 2]
    return x_meas


def simulate_closed_loop(true_params: RigParams, controller: CompiledController,
                         ref_flag: np.ndarray, *, seed: int = 0, sensor_noise: bool = True,
                         x_c0: np.ndarray | None = None) -> ClosedLoopResult:
    """One closed-loop run from rest.

    Parameters
    ----------
    true_params : RigParams
        The twin's true rig.
    controller : CascadedController or PIDController
        Built on the nominal rig; reset here.
    ref_flag : ndarray, shape (4, N, 3)
        Cylinder reference flag at the controller's rate, m and derivatives.
    seed : int
        Sensor-noise seed.
    sensor_noise : bool
    x_c0 : ndarray, shape (3,), m, optional
        Start position; default the reference's first position (no initial error).

    Returns
    -------
    ClosedLoopResult
    """
    ref = np.asarray(ref_flag, dtype=np.float64)
    loop = ClosedLoop(true_params, controller, seed=seed, sensor_noise=sensor_noise)
    loop.restart(ref[0, 0] if x_c0 is None and ref.ndim == 3 and ref.shape[1] else x_c0)
    return loop.run(ref)


class TwinPlant:
    """The twin behind the identification's plant interface.

    A :class:`~tumourmimic.control.identification.RecordingPlant`: besides the sample by
    sample :meth:`advance` it records a held input in one compiled loop (:meth:`hold_inputs`).
    """

    def __init__(self, twin: Twin):
        self.twin = twin

    def reset(self) -> np.ndarray:
        """Restart the twin at rest at home; the readings."""
        return self.twin.reset()

    def hold_pistons(self, hold: bool) -> None:
        """Clamp (True) or release (False) all three pistons where they are."""
        for i in range(N_CYLINDERS):
            if hold:
                self.twin.clamp_piston(i)
            else:
                self.twin.release_piston(i)

    def advance(self, u6: np.ndarray, dt_s: float) -> np.ndarray:
        """Hold ``u6`` for ``dt_s``; the readings."""
        return self.twin.advance(u6, dt_s)

    def hold_inputs(self, u6: np.ndarray, dt_s: float, n_samples: int, *,
                    watch: Sequence[int] = (), span: float = math.inf,
                    after: int = 0) -> np.ndarray:
        """Hold ``u6`` for up to ``n_samples`` samples in one compiled loop; readings (M, 9).

        See :meth:`tumourmimic.twin.plant.Twin.hold_inputs` (the stop test).
        """
        return self.twin.hold_inputs(u6, dt_s, n_samples, watch=watch, span=span, after=after)


def identification_plant(true_params: RigParams, *, seed: int = 0,
                         sensor_noise: bool = True) -> TwinPlant:
    """A twin on the true rig wrapped as an identification plant."""
    return TwinPlant(Twin(true_params, seed=seed, sensor_noise=sensor_noise))


def identify_on_twin(true_params: RigParams, nominal: RigParams, *, seed: int = 0,
                     sensor_noise: bool = True,
                     settings: IdentificationSettings | None = None) -> IdentificationResult:
    """Run the valve identification on a twin of ``true_params`` (what the CLI does).

    Parameters
    ----------
    true_params : RigParams
        The twin's true rig.
    nominal : RigParams
        The controller's nominal rig (volumes used to convert pressure rates to flows).
    seed : int
        Sensor-noise seed of the identification twin.
    """
    plant = identification_plant(true_params, seed=seed, sensor_noise=sensor_noise)
    info = {"plant": f"digital twin: {true_params.name}", "noise_seed": str(seed)}
    return identify_valves(plant, nominal, settings, info)


def make_controller(kind: str, nominal: RigParams, settings: ControllerParams,
                    valve_map: ValveMap | None = None) -> CompiledController:
    """``"cascaded"`` (needs ``valve_map``) or ``"pid"``, built on the nominal rig."""
    if kind == "cascaded":
        if valve_map is None:
            raise ControllerParameterError("the cascaded controller needs a valve map",
                                           source="valve_map")
        return CascadedController(nominal, valve_map, settings)
    if kind == "pid":
        return PIDController(nominal, settings, valve_map)
    raise ControllerParameterError(f"unknown controller {kind!r} (cascaded, pid)",
                                   source="controller")


def tracking_evaluator(kind: str, nominal: RigParams, true_params: RigParams, *,
                       valve_map: ValveMap | None = None,
                       duration_s: float = 3.0 * tuning.DEFAULT_PERIOD_S,
                       settle_s: float = tuning.DEFAULT_SETTLE_S,
                       seeds: tuple[int, ...] = (0,)) -> Callable[[ControllerParams], float]:
    """``evaluate(settings) -> rms_mm`` on the default motion (for the tuning searches).

    The 3D end-effector RMS error of the twin's TRUE state after ``settle_s``, for the
    default motion of :func:`tumourmimic.control.tuning.default_motion_flag` over
    ``duration_s`` at the control rate, averaged over the sensor-noise ``seeds`` (stick-slip
    makes a single noise realisation a rough judge).
    """

    def evaluate(settings: ControllerParams) -> float:
        dt = settings.rates.dt_s
        t = np.arange(round(duration_s / dt)) * dt
        x_flag = kinematics.cylinder_flag_from_end_effector(tuning.default_motion_flag(t),
                                                            nominal.geometry)
        rms = []
        for seed in seeds:
            controller = make_controller(kind, nominal, settings, valve_map)
            res = simulate_closed_loop(true_params, controller, x_flag, seed=seed)
            rms.append(res.rms_max_mm(settle_s)[0])
        return float(np.mean(rms))

    return evaluate


def tune_on_twin(kind: str, nominal: RigParams, true_params: RigParams, *,
                 valve_map: ValveMap | None = None, base: ControllerParams | None = None,
                 seeds: tuple[int, ...] = (0, 1), log: Callable[[str], None] | None = None,
                 **search: object) -> tuple[ControllerParams, tuning.SearchLog]:
    """The documented gain search for ``kind`` ("pid" or "cascaded") on the twin.

    Runs :func:`tumourmimic.control.tuning.tune_pid` or
    :func:`~tumourmimic.control.tuning.tune_cascaded` with :func:`tracking_evaluator`
    (default motion, three periods, the first one not judged, mean over the noise
    ``seeds``); ``search`` is passed on (grids, evaluation budget).
    """
    base = base or load_controller_params()
    evaluate = tracking_evaluator(kind, nominal, true_params, valve_map=valve_map, seeds=seeds)
    if kind == "pid":
        return tuning.tune_pid(evaluate, base, log=log, **search)  # type: ignore[arg-type]
    if kind == "cascaded":
        return tuning.tune_cascaded(evaluate, base, log=log, **search)  # type: ignore[arg-type]
    raise ControllerParameterError(f"unknown controller {kind!r} (cascaded, pid)",
                                   source="controller")
