r"""The closed loop on the wall clock: controller and supervisor here, the plant in an I/O box.

:class:`RemoteLoop` offers the interface of the offline
:class:`~tumourmimic.experiment.closed_loop.ClosedLoop` (``restart``, ``run(ref_flag) ->
ClosedLoopResult``, ``tripped``, ``hold_done``, ``trip_report``, ``time_s``,
``stop_contact``), so :func:`~tumourmimic.experiment.runner.run_experiment` runs the same
motions, ILC, supervisor and result files against a box behind the UDP protocol
(:mod:`tumourmimic.realtime.protocol`). Per control sample ``k``:

.. code-block:: text

    sensor frame k (readings at t_k [, true state])   <- box
    u_k = control_sample(readings, ref[k])               # control.sample, as offline:
                                                         # controller, then supervisor
                                                         # (trip: u = 0, the safe state)
    command frame k (u_k, enable)                        -> box, which holds u_k over T

Two modes, chosen by the box in the handshake:

- lock-step: the box advances one sample per command frame. The loop runs in the
  caller's thread, sample by sample; no deadline. Over loopback this reproduces the
  offline loop bit for bit (same kernels, same noise stream, same order of operations).
- paced: the box samples on its own clock. A worker thread runs the cycles
  continuously, also between two ``run`` calls (then on a held reference: the last
  position of the last piece, derivatives zero; counted as ``bridge_cycles``), so the
  runner's work between trials (ILC update, metrics) never stalls the loop. The worker
  sleeps until just before the expected frame, then spins on the socket
  (:mod:`~tumourmimic.realtime.scheduler`), on its own core and with SCHED_FIFO where
  allowed, the garbage collector off.

Timing faults end the run like a supervisor trip (safe state, exit status 3): a streak of
:data:`DEFAULT_LATE_STREAK` late cycles (the command left after the cycle's deadline, or
the box reports it arrived after its sample), a box that stops answering
(:data:`LOST_AFTER_S` without a frame, or the host's port unreachable), or a box that
closed its valves on its own (watchdog).
"""

from __future__ import annotations

import collections
import gc
import os
import socket
import sys
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from tumourmimic.control import _kernels as ck
from tumourmimic.control import sample as cs
from tumourmimic.control import supervisor as sv
from tumourmimic.control.cascaded import D_F_U, D_P_D
from tumourmimic.errors import TumourMimicError
from tumourmimic.experiment.closed_loop import (
    DEFAULT_HOLD_S,
    ClosedLoopResult,
    frozen_reference,
    measured_positions,
)
from tumourmimic.realtime import protocol as pr
from tumourmimic.realtime import worker
from tumourmimic.realtime.handshake import handshake
from tumourmimic.realtime.scheduler import claim_realtime, clock, percentiles_us, wait_until
from tumourmimic.rig import kinematics
from tumourmimic.rig.params import N_CYLINDERS, RigParams
from tumourmimic.rig.ports import N_SENSORS, N_VALVE_INPUTS

#: Late cycles in a row that end the run.
DEFAULT_LATE_STREAK = 3
#: Paced: no valid sensor frame for this long means the box is lost, s.
LOST_AFTER_S = 8e-3
#: Lock-step: resend the command after this long without an answer, s.
RESEND_S = 5e-3
#: Lock-step: no answer for this long means the box is lost, s (the box is not paced).
LOCKSTEP_LOST_AFTER_S = 2.0
#: Paced: a command must leave this far into its cycle at the latest (fraction of T).
DEADLINE_FRACTION = 0.8
#: Paced: a sensor frame that arrives this far after its expected time is late (of T).
LATE_FRACTION = 0.5
_STATS_CAPACITY = 1 << 21
#: SCHED_FIFO priorities (where allowed): the cycle worker, and the runner's thread during
#: a paced session (the box takes :data:`tumourmimic.realtime.box.BOX_PRIORITY`).
WORKER_PRIORITY = 10
MAIN_PRIORITY = 5


def _raise_priority(priority: int) -> tuple[int, int] | None:
    try:
        old = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return old
    except (AttributeError, OSError):
        return None


def _restore_priority(old: tuple[int, int] | None) -> None:
    if old is not None:
        try:
            os.sched_setscheduler(0, old[0], os.sched_param(old[1]))
        except (AttributeError, OSError):
            pass
#: Between two runs the reference is extrapolated this long, then held, s.
BRIDGE_EXTRAPOLATE_S = 0.02
_BRIDGE_ROWS = 4096


def _extrapolate(row: np.ndarray, h: float) -> np.ndarray:
    """Flag row (4, 3) (x, x', x'', x''') carried ``h`` seconds on by its Taylor series.

    Beyond :data:`BRIDGE_EXTRAPOLATE_S` the position reached there is held.
    """
    if h > BRIDGE_EXTRAPOLATE_S:
        out = _extrapolate(row, BRIDGE_EXTRAPOLATE_S)
        out[1:] = 0.0
        return out
    x, v, a, j = row
    out = np.empty((4, N_CYLINDERS))
    out[0] = x + h * (v + h * (a / 2.0 + h * j / 6.0))
    out[1] = v + h * (a + h * j / 2.0)
    out[2] = a + h * j
    out[3] = j
    return out


class IOError_(TumourMimicError):
    """The I/O box could not be reached or does not speak the protocol."""


#: The arrays of a job (shape after the sample axis), in the order of its job file.
_JOB_LAYOUT = {"ref": (4, N_CYLINDERS), "sensors": (N_SENSORS,), "u": (N_VALVE_INPUTS,),
               "diag": (ck.N_DIAG,), "ev": (pr.N_EVAL,)}


class _Job:
    """One ``run`` call: its reference and its records (in ``arrays`` when given: a job file
    shared with the cycle's process)."""

    def __init__(self, ref_k: np.ndarray, t0: float,
                 arrays: dict[str, np.ndarray] | None = None):
        n = ref_k.shape[0]
        self.n = n
        self.t0 = t0
        self.i = 0
        if arrays is None:
            self.ref = ref_k
            self.sensors = np.empty((n, N_SENSORS))
            self.u = np.empty((n, N_VALVE_INPUTS))
            self.diag = np.zeros((n, ck.N_DIAG))
            self.ev = np.empty((n, pr.N_EVAL))
        else:  # diag starts at zero: a new file is zero-filled
            self.ref, self.sensors, self.u, self.diag, self.ev = (
                arrays[name] for name in _JOB_LAYOUT)
            if ref_k is not self.ref:
                self.ref[:] = ref_k
        self.id = 0
        self.file: Any = None
        self.k_trip: int | None = None
        self.step = n
        self.k_chunk = 0
        self.started_tripped = False
        self.on_chunk: Any = None
        self.views: dict[str, np.ndarray] = {}
        self.done = threading.Event()
        self.error: BaseException | None = None


class RemoteLoop:
    """Controller and supervisor on the wall clock against the I/O box at ``url``.

    Parameters
    ----------
    url : str
        ``udp://HOST:PORT`` of the box.
    controller : CascadedController or PIDController
        Built on the nominal rig; reset by :meth:`restart` on the box's first readings.
    nominal : RigParams
        The controller's rig (supervisor limits, kinematics of the records).
    supervise : bool
    hold_s : float, s
        Safe-state hold after a trip.
    late_streak : int
        Late cycles in a row that trip the loop.
    connect_timeout_s : float, s
    """

    def __init__(self, url: str, controller: Any, *, nominal: RigParams, supervise: bool = True,
                 hold_s: float = DEFAULT_HOLD_S, late_streak: int = DEFAULT_LATE_STREAK,
                 connect_timeout_s: float = 5.0):
        try:
            host, port = pr.parse_url(url)
        except ValueError as exc:
            raise IOError_(str(exc), source="io_url") from None
        self.url = url
        self.controller = controller
        self.nominal = nominal
        self.dt_s = float(controller.dt_s)
        self._kind = cs.CONTROLLER_KINDS[controller.name]
        self.supervise = bool(supervise)
        self._sv_params = sv.pack_supervisor_params(nominal, self.dt_s)
        self.supervisor_state = sv.new_supervisor_state()
        self._hold_samples = max(1, round(hold_s / self.dt_s))
        self._hold_left = self._hold_samples
        self.late_streak_limit = int(late_streak)
        #: End-stop contacts are not reported by the protocol: "none seen" (-1).
        self.stop_contact = np.zeros((2, N_CYLINDERS))
        self.stop_contact[1] = -1.0
        self.time_s = 0.0
        self._frozen = np.zeros((4, 1, N_CYLINDERS))
        self._u = np.zeros(N_VALVE_INPUTS)
        self._diag = np.zeros(ck.N_DIAG)
        self._sensors = np.zeros(N_SENSORS)
        self._ev = np.zeros(pr.N_EVAL)
        self._tx = bytearray(pr.COMMAND_SIZE)
        self._rx = bytearray(pr.MAX_DATAGRAM + 1)
        self._rt_trip: dict[str, Any] | None = None
        self._estop_pending = False
        self._started = False
        self._lost = False
        self._closing = False
        self._heartbeat = 0
        self._counts = collections.Counter()
        # shared memory: the cycle's process writes them, report() reads them
        self._jitter = worker.shared_array(_STATS_CAPACITY)
        self._rtt = worker.shared_array(_STATS_CAPACITY)
        self._ctl = worker.shared_array(worker.CTL_SIZE)
        self._child: int | None = None
        self._main_policy: tuple[int, int] | None = None
        self._conn: Any = None
        self._in_child = False
        self._job_ids = 0
        self._open_jobs: dict[int, _Job] = {}
        self._n_jitter = 0
        self._n_rtt = 0
        self._box_counters = (0, 0, 0)
        self._late_run = 0
        self.scheduler: dict[str, object] = {"cpu": None, "sched_fifo": False}
        self._gc_was_enabled = gc.isenabled()
        self._switch = sys.getswitchinterval()
        self._warm_up()
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.sock.connect((host, port))
        except OSError as exc:
            self.sock.close()
            raise IOError_(f"cannot reach {url}: {exc.strerror or exc}", source="io_url") from None
        self.sock.setblocking(False)
        self.session = int.from_bytes(os.urandom(4), "little") or 1
        self._queue: collections.deque[_Job] = collections.deque()
        self._cv = threading.Condition()
        self._worker: threading.Thread | None = None
        try:
            self.ack = self._hello(0, connect_timeout_s)
        except BaseException:
            self.sock.close()
            raise
        if round(self.ack.period_ns) != round(self.dt_s * 1e9):
            self.sock.close()
            raise IOError_(f"the box samples at {self.ack.rate_hz:g} Hz, the controller runs at "
                           f"{1.0 / self.dt_s:g} Hz", source="io_url")
        self.lockstep = bool(self.ack.capabilities & pr.CAP_LOCKSTEP)
        self.evaluation = bool(self.ack.capabilities & pr.CAP_EVALUATION)
        gc.disable()
        # the handshake reset the plant once, as the offline loop's constructor does
        self._reset_controller()

    def _warm_up(self) -> None:
        # compile (or load) the cycle kernel on copies, before the box's clock matters
        c = self.controller
        rows = np.zeros((1, N_SENSORS)), np.zeros((1, N_VALVE_INPUTS)), np.zeros((1, ck.N_DIAG))
        ref = np.zeros((1, 4, N_CYLINDERS))
        ref[0, 0] = self.nominal.geometry.home_cylinder_position_m
        cs.control_sample(self._kind, c.state.copy(), c.param_vector, c.table, self.supervise,
                          self.supervisor_state.copy(), self._sv_params, 0.0, False,
                          self._sensors, ref[0], self._u.copy(), self._diag.copy(), 0, *rows)

    # ------------------------------------------------------------------ transport
    def _recv(self) -> pr.Frame | None:
        """One datagram if waiting (decoded; None for none or a dropped one)."""
        try:
            n = self.sock.recv_into(self._rx)
        except (BlockingIOError, InterruptedError):
            return None
        except ConnectionRefusedError:
            self._lost = True
            return None
        except OSError:
            self._lost = True
            return None
        frame, _why = pr.decode(self._rx, n)
        if frame is None:
            self._counts["malformed"] += 1
            return None
        if frame.session != self.session:
            self._counts["stale"] += 1
            return None
        return frame

    def _send(self, data: bytes | bytearray) -> None:
        try:
            self.sock.send(data)
        except ConnectionRefusedError:
            self._lost = True
        except BlockingIOError:
            self._counts["send_blocked"] += 1
        except OSError:
            self._lost = True

    def _hello(self, flags: int, timeout_s: float) -> pr.HelloAck:
        """Handshake: HELLO until HELLO_ACK and sensor frame 0 are in (resent every 0.2 s)."""
        def send(data: bytes) -> None:
            self._lost = False
            self._send(data)

        ack, frame, now = handshake(self.sock, pr.encode_hello(self.session, flags), send,
                                    self._recv, timeout_s, self.url, IOError_)
        self._offset = now - frame.box_time_us * 1e-6
        self._take(frame, now)
        self._seq = 0
        return ack

    def _take(self, frame: pr.SensorFrame, now: float) -> None:
        self._sensors[:] = frame.readings
        if frame.evaluation is not None:
            self._ev[:] = frame.evaluation
        self._last_frame_t = now
        self._last_box_us = frame.box_time_us
        self._last_status = frame.status
        self._box_counters = (frame.late_cmds, frame.lost_cmds, frame.bad_frames)
        # host clock minus box clock: the smallest transit seen, creeping up slowly
        # (0.1 us per frame) so that a drifting box clock is followed
        offset = now - frame.box_time_us * 1e-6
        self._offset = min(self._offset + 1e-7, offset)
        if frame.cmd_seq != pr.NO_SEQ and self._n_rtt < _STATS_CAPACITY:
            self._rtt[self._n_rtt] = frame.rtt_us * 1e-6
            self._n_rtt += 1

    def _command(self, seq: int, enable: bool) -> None:
        self._heartbeat ^= 1
        flags = (pr.CMD_ENABLE if enable else 0) | (pr.CMD_HEARTBEAT if self._heartbeat else 0)
        pr.encode_command_into(self._tx, self.session, seq, flags, self._last_box_us, self._u)
        self._send(self._tx)

    # ------------------------------------------------------------------ interface
    def restart(self, x_c0: np.ndarray | None = None) -> None:
        """Restart the box's plant at rest at home; reset controller and supervisor on it."""
        if x_c0 is not None:
            raise IOError_("a remote plant always restarts at home", source="x_c0")
        self._stop_worker()
        self._hello(pr.HELLO_RESTART, 5.0)
        self._reset_controller()

    def _reset_controller(self) -> None:
        c = self.controller
        cs.controller_reset(self._kind, c.state, c.param_vector, c.table, self._sensors)
        sv.supervisor_reset(self.supervisor_state, self._sv_params, self._sensors)
        self._hold_left = self._hold_samples
        self._frozen = np.zeros((4, 1, N_CYLINDERS))
        self._rt_trip = None
        self._estop_pending = False
        self._late_run = 0
        self._tripped_flag = False
        self.time_s = 0.0
        home = np.asarray(self.nominal.geometry.home_cylinder_position_m, dtype=float)
        self._bridge = np.zeros((1, 4, N_CYLINDERS))
        self._bridge[0, 0] = home
        # paced: the worker starts with the first run, so that the runner's preparations
        # (imports, loading compiled kernels: the interpreter lock held for tens of ms)
        # are done; until then the box ticks with its valves closed and no watchdog armed
        self._started = False

    @property
    def tripped(self) -> bool:
        """True once the supervisor or the timing checks have tripped (until restart)."""
        return self._rt_trip is not None or self.supervisor_state[sv.S_TRIPPED] != 0.0

    @property
    def hold_done(self) -> bool:
        """True when a trip's safe state has been held for the hold time (or cannot be)."""
        return self.tripped and (self._hold_left <= 0 or self._lost)

    def trip_report(self) -> dict[str, object] | None:
        """What tripped: the I/O timing report, else the supervisor's."""
        if self._rt_trip is not None:
            return dict(self._rt_trip)
        return sv.describe_trip(self.supervisor_state)

    def estop(self, t_s: float) -> None:
        """Latch the safe state from time ``t_s`` on (code ``operator-stop``), as offline."""
        sv.latch_operator_stop(self.supervisor_state, float(t_s))
        if self._child is not None:  # the cycle's process latches it at its next cycle
            self._post(("estop", float(t_s)))

    def run(self, ref_flag: np.ndarray, *, chunk_samples: int | None = None,
            on_chunk: Callable[[int, int, dict[str, np.ndarray]], bool] | None = None
            ) -> ClosedLoopResult:
        """Drive the reference ``ref_flag`` (4, N, 3) on the box, continuing from now.

        ``chunk_samples`` and ``on_chunk`` as in
        :meth:`tumourmimic.experiment.closed_loop.ClosedLoop.run`: ``on_chunk(k0, k1,
        arrays) -> estop`` after every chunk (in paced mode from the calling thread while
        the worker runs on); a true return latches the safe state.
        """
        ref = np.asarray(ref_flag, dtype=np.float64)
        if ref.ndim != 3 or ref.shape[0] != 4 or ref.shape[2] != N_CYLINDERS:
            raise ValueError(f"ref_flag must have shape (4, N, 3), got {ref.shape}")
        if not np.all(np.isfinite(ref)):
            raise ValueError("ref_flag must be finite")
        if self._estop_pending:
            self._estop_pending = False
            self.estop(self.time_s)
        was_tripped = self.tripped
        ref_k = np.ascontiguousarray(ref.transpose(1, 0, 2))
        if not self.lockstep and worker.CAN_FORK:
            jf = worker.JobFile.create(ref_k.shape[0], _JOB_LAYOUT)
            job = _Job(ref_k, self.time_s, jf.arrays)
            job.file = jf
            self._job_ids += 1
            job.id = self._job_ids
        else:
            job = _Job(ref_k, self.time_s)
        job.started_tripped = was_tripped
        job.step = job.n if chunk_samples is None else max(1, int(chunk_samples))
        job.on_chunk = on_chunk
        job.views = {"x_true": job.ev[:, pr.EVAL_X:pr.EVAL_X + 3],
                     "v_true": job.ev[:, pr.EVAL_V:pr.EVAL_V + 3],
                     "p_true": job.ev[:, pr.EVAL_P:pr.EVAL_P + 6], "sensors": job.sensors,
                     "u": job.u, "x_d": job.ref[:, 0]}
        if self.lockstep:
            if not self._lost:
                self._run_lockstep(job)
        elif job.file is not None:
            try:
                self._run_in_process(job, on_chunk)
            except BaseException:
                self._drop_job_file(job)
                raise
        elif self._worker is None and not self._lost and not self._started:
            self._queue.append(job)
            self._start_worker()
            self._wait(job, on_chunk)
        elif self._worker is None or not self._worker.is_alive():
            if not self._lost:  # it ends only when the box is lost (or on a bug)
                raise IOError_("the real-time worker stopped", source="io_url")
        else:
            self._queue.append(job)
            self._wait(job, on_chunk)
        return self._result(job, ref, was_tripped)

    def _wait(self, job: _Job, on_chunk: Any) -> None:
        """Wait for the worker to finish ``job``, handing its chunks to ``on_chunk``."""
        while True:
            # wake up rarely: every wake-up takes the interpreter lock from the worker
            finished = job.done.wait(
                0.5 if on_chunk is None else min(0.5, max(0.01, job.step * self.dt_s / 2)))
            k0, k1 = job.k_chunk, job.i
            if on_chunk is not None and (k1 - k0 >= job.step or (finished and k1 > k0)):
                self._chunk(job, k0, k1)
            if finished:
                break
            if self._worker is None or not self._worker.is_alive():
                if self._lost:
                    break
                raise IOError_("the real-time worker stopped", source="io_url")
        if job.error is not None:
            raise job.error

    def _chunk(self, job: _Job, k0: int, k1: int) -> None:
        """Hand samples ``k0:k1`` to the chunk hook; an e-stop it asks for is latched."""
        job.k_chunk = k1
        if job.on_chunk(k0, k1, job.views):
            if k1 < job.n:
                self.estop(job.t0 + k1 * self.dt_s)
            elif not self.tripped:
                self._estop_pending = True

    def _result(self, job: _Job, ref: np.ndarray, was_tripped: bool) -> ClosedLoopResult:
        # the bookkeeping of ClosedLoop.run: after a trip the reference is frozen
        n = job.i
        # copies: the records of a paced job live in a file shared with the cycle's process
        sensors, u, diag, ev = (np.array(a[:n]) for a in (job.sensors, job.u, job.diag,
                                                           job.ev))
        self._drop_job_file(job)
        tripped_at = None
        k_trip = 0 if was_tripped else job.k_trip
        if k_trip is not None:
            tripped_at = None if was_tripped else k_trip
            ref = frozen_reference(ref, n, k_trip, self._frozen if was_tripped else None)
            if n:
                self._frozen = ref[:, n - 1:n].copy()
        elif n:
            self._frozen = ref[:, n - 1:n].copy()
        geometry = self.nominal.geometry
        x_meas = measured_positions(sensors, geometry)
        if self.evaluation:
            x_true = ev[:, pr.EVAL_X:pr.EVAL_X + 3].copy()
            v_true = ev[:, pr.EVAL_V:pr.EVAL_V + 3].copy()
            p_true = ev[:, pr.EVAL_P:pr.EVAL_P + 6].copy()
            r_true = ev[:, pr.EVAL_R:pr.EVAL_R + 3].copy()
        else:  # a real rig: the sensors are all there is
            x_true, v_true, p_true = x_meas.copy(), None, sensors[:, 3:].copy()
            r_true = kinematics.end_effector_from_cylinders(x_meas, geometry)
        self.time_s += n * self.dt_s
        return ClosedLoopResult(
            t_s=np.arange(n) * self.dt_s, x_ref=ref[0, :n].copy(), x_true=x_true,
            x_meas=x_meas, r_true=r_true, p_true=p_true, p_meas=sensors[:, 3:].copy(),
            p_des=diag[:, D_P_D:D_P_D + 6].copy(), u=u, f_u_hat=diag[:, D_F_U:D_F_U + 3].copy(),
            diag=diag, v_true=v_true, tripped_at=tripped_at, geometry=geometry)

    # ------------------------------------------------------------------ one cycle
    def _step(self, job: _Job | None, ref: np.ndarray, k: int, t: float,
              row: int = 0) -> bool:
        """Controller and supervisor on the current readings; records row ``job.i``.

        Without a job (bridging) the row ``row`` of the bridge records is written.
        """
        c = self.controller
        before = self.tripped
        if job is not None:
            i = job.i
            if before and job.k_trip is None and not job.started_tripped:
                job.k_trip = i  # latched between two samples (e-stop, I/O trip)
            job.ev[i] = self._ev
            out = (job.sensors, job.u, job.diag)
        else:
            i = row
            self._bridge_ev[i] = self._ev
            out = (self._bridge_sensors, self._bridge_u, self._bridge_diag)
        tripped = cs.control_sample(self._kind, c.state, c.param_vector, c.table,
                                    self.supervise, self.supervisor_state, self._sv_params, t,
                                    before, self._sensors, ref[k], self._u, self._diag, i, *out)
        tripped = tripped or self.tripped
        if job is not None:
            if tripped and not before and job.k_trip is None:
                job.k_trip = i
            job.i += 1
        elif tripped and not before:
            self._bridge_trip_row = row
        if tripped:
            self._hold_left -= 1
        return tripped

    def _trip_io(self, name: str, detail: str, t: float, job: _Job | None,
                 **extra: Any) -> None:
        if self.tripped:
            return
        self._rt_trip = {"name": name, "code": None, "t_s": round(t, 6), "channel": "I/O",
                         "detail": detail, "host_monotonic_s": clock(), **extra}
        if job is not None and job.k_trip is None:
            job.k_trip = job.i

    # ------------------------------------------------------------------ lock-step
    def _run_lockstep(self, job: _Job) -> None:
        import select

        self._diag[:] = 0.0
        dt = self.dt_s
        for k in range(job.n):
            t = job.t0 + k * dt
            tripped = self._step(job, job.ref, k, t)
            seq = self._seq
            self._command(seq, enable=not tripped)
            sent = clock()
            deadline = sent + LOCKSTEP_LOST_AFTER_S
            resend = sent + RESEND_S
            frame = None
            while frame is None:
                frame = self._recv()
                if isinstance(frame, pr.SensorFrame) and frame.seq == seq + 1:
                    break
                if frame is not None:
                    # an answer we already have: our resend was for a late, not a lost, frame
                    self._counts["stale"] += 1
                    if isinstance(frame, pr.SensorFrame) and frame.seq <= seq:
                        self._counts["late_answers"] += 1
                    frame = None
                    continue
                now = clock()
                if self._lost or now > deadline:
                    why = ("its port is closed (connection refused)" if self._lost else
                           f"no answer for {now - sent:.1f} s")
                    self._lost = True
                    self._trip_io("box-lost", f"the I/O box at {self.url} stopped answering "
                                  f"after sample {seq}: {why}, detected "
                                  f"{(now - sent) * 1e3:.1f} ms after the last command", t,
                                  job, after_last_command_ms=round((now - sent) * 1e3, 3))
                    return
                if now > resend:  # our command or its answer was lost: again
                    self._command(seq, enable=not tripped)
                    self._counts["resent"] += 1
                    resend = now + RESEND_S
                select.select([self.sock], [], [], min(0.01, max(0.0, resend - now)))
            self._take(frame, clock())
            self._seq = frame.seq
            self._counts["cycles"] += 1
            if frame.status & pr.ST_SAFE and not tripped:
                self._trip_io("box-safe-state", "the I/O box closed its valves on its own "
                              "(status SAFE" + (", watchdog" if frame.status & pr.ST_WATCHDOG
                                                else "") + ")", t + dt, job)
            if job.on_chunk is not None and (job.i - job.k_chunk >= job.step or job.i == job.n):
                self._chunk(job, job.k_chunk, job.i)
            if self.tripped and self._hold_left <= 0:
                break
        if job.on_chunk is not None and job.i > job.k_chunk:
            self._chunk(job, job.k_chunk, job.i)

    # ------------------------------------------------------------------ paced
    def _start_worker(self) -> None:
        self._started = True
        self._closing = False
        self._current: _Job | None = None
        self._bridge_sensors = np.empty((_BRIDGE_ROWS, N_SENSORS))
        self._bridge_u = np.empty((_BRIDGE_ROWS, N_VALVE_INPUTS))
        self._bridge_diag = np.empty((_BRIDGE_ROWS, ck.N_DIAG))
        self._bridge_ev = np.empty((_BRIDGE_ROWS, pr.N_EVAL))
        self._bridge_ref = np.zeros((_BRIDGE_ROWS, 4, N_CYLINDERS))
        self._bridge_trip_row: int | None = None
        sys.setswitchinterval(1e-4)
        # The worker shares the interpreter lock with this thread: when this thread holds
        # it and the scheduler preempts it, the worker waits. Below the worker's priority
        # but above ordinary processes, this thread hands the lock back within the switch
        # interval (where SCHED_FIFO is allowed; otherwise nothing changes).
        self._main_policy = _raise_priority(MAIN_PRIORITY)
        self._worker = threading.Thread(target=self._paced, name="tumourmimic-io", daemon=True)
        self._worker.start()

    def _stop_worker(self) -> None:
        self._stop_process()
        if self._worker is not None:
            with self._cv:
                self._closing = True
                self._cv.notify()
            self._worker.join(5.0)
            self._worker = None
            sys.setswitchinterval(self._switch)
            _restore_priority(self._main_policy)

    # ------------------------------------------------------------------ paced, own process
    def _start_process(self) -> None:
        """Fork the cycle's process (see :mod:`tumourmimic.realtime.worker`)."""
        import multiprocessing

        self._started = True
        self._closing = False
        self._current = None
        self._bridge_sensors = np.empty((_BRIDGE_ROWS, N_SENSORS))
        self._bridge_u = np.empty((_BRIDGE_ROWS, N_VALVE_INPUTS))
        self._bridge_diag = np.empty((_BRIDGE_ROWS, ck.N_DIAG))
        self._bridge_ev = np.empty((_BRIDGE_ROWS, pr.N_EVAL))
        self._bridge_ref = np.zeros((_BRIDGE_ROWS, 4, N_CYLINDERS))
        self._bridge_trip_row = None
        self._ctl[:] = 0.0
        self._ctl[worker.CTL_JOB_ID] = -1.0
        self._child_error: str | None = None
        self._snapshot_seen = 0
        parent_end, child_end = multiprocessing.Pipe(duplex=True)
        pid = os.fork()
        if pid == 0:  # the child: never returns
            parent_end.close()
            self._child_main(child_end)
        child_end.close()
        self._conn = parent_end
        self._child = pid
        # Between two pieces the runner's work (results, ILC update, the next job file)
        # decides how many cycles run on the held reference (bridge cycles, adopted as the
        # next piece's first rows): above ordinary processes, below the cycle and the box,
        # it is done quickly on a loaded machine, and the cycle's process still preempts
        # it (it has its own interpreter lock). Where SCHED_FIFO is allowed; restored at
        # the stop.
        self._main_policy = _raise_priority(MAIN_PRIORITY)

    def _child_main(self, conn: Any) -> None:
        import signal

        code = 0
        try:
            self._in_child = True
            self._conn = conn
            self._parent_pid = os.getppid()
            try:  # the runner handles Ctrl-C and SIGTERM, and stops this process
                signal.signal(signal.SIGINT, signal.SIG_IGN)
                signal.signal(signal.SIGTERM, signal.SIG_IGN)
            except ValueError:
                pass
            self.scheduler = claim_realtime(WORKER_PRIORITY)
            # the first touches of the pages copied at the fork (kernels, buffers) cost
            # milliseconds: take them before the first frame is due
            self._rehearse()
            self._paced_cycles()
            conn.send(("final", self._shared_state(None, final=True)))
        except BaseException as exc:  # reported to the runner, then exit
            code = 1
            try:
                conn.send(("error", f"{type(exc).__name__}: {exc}"))
            except BaseException:  # the runner is gone too
                pass
        finally:
            os._exit(code)

    def _rehearse(self) -> None:
        """Two bridge cycles on throw-away state, then everything put back.

        The first cycle in a new process costs milliseconds (the pages copied at the fork,
        first calls): paid here, before the first frame is due, not inside a cycle.
        """
        c = self.controller
        saved = (c.state.copy(), self.supervisor_state.copy(), self._u.copy(),
                 self._diag.copy(), self._hold_left, self._bridge_trip_row, self._rt_trip)
        for row in range(2):
            self._bridge_ref[row] = _extrapolate(self._bridge[0], (row + 1) * self.dt_s)
            self._step(None, self._bridge_ref, row, self.time_s, row)
            pr.encode_command_into(bytearray(pr.COMMAND_SIZE), self.session, 0, 0, 0, self._u)
        (c.state[:], self.supervisor_state[:], self._u[:], self._diag[:], self._hold_left,
         self._bridge_trip_row, self._rt_trip) = saved

    def _shared_state(self, job: _Job | None, *, final: bool = False) -> dict[str, Any]:
        """What the runner's copy of the loop needs from the child (after a job, at exit)."""
        state: dict[str, Any] = {
            "sv": self.supervisor_state.copy(), "rt_trip": self._rt_trip,
            "hold_left": self._hold_left, "lost": self._lost, "late_run": self._late_run}
        if job is not None:
            state.update(i=job.i, k_trip=job.k_trip)
        if final:
            c = self.controller
            state.update(
                ctrl=c.state.copy(), sensors=self._sensors.copy(), ev=self._ev.copy(),
                u=self._u.copy(), diag=self._diag.copy(), seq=self._seq,
                last_box_us=self._last_box_us, offset=self._offset,
                last_frame_t=self._last_frame_t, last_status=self._last_status,
                heartbeat=self._heartbeat, **self._stats())
        return state

    def _stats(self) -> dict[str, Any]:
        return {"counts": dict(self._counts), "box_counters": self._box_counters,
                "n_jitter": self._n_jitter, "n_rtt": self._n_rtt,
                "scheduler": dict(self.scheduler)}

    def _apply_state(self, state: dict[str, Any]) -> None:
        self.supervisor_state[:] = state["sv"]
        self._rt_trip = state["rt_trip"]
        self._hold_left = state["hold_left"]
        self._lost = state["lost"]
        self._late_run = state["late_run"]
        if "ctrl" in state:
            self.controller.state[:] = state["ctrl"]
            for name in ("sensors", "ev", "u", "diag"):
                getattr(self, "_" + name)[:] = state[name]
            for name in ("seq", "last_box_us", "offset", "last_frame_t", "last_status",
                         "heartbeat"):
                setattr(self, "_" + name, state[name])
        if "counts" in state:
            self._counts = collections.Counter(state["counts"])
            self._box_counters = tuple(state["box_counters"])
            self._n_jitter, self._n_rtt = state["n_jitter"], state["n_rtt"]
            self.scheduler = state["scheduler"]

    def _pump_child(self, k: int) -> None:
        """The child, once per cycle: one message from the runner, if any."""
        if k & 63 == 0 and os.getppid() != self._parent_pid:
            self._closing = True  # the runner is gone
            return
        conn = self._conn
        if not conn.poll():
            return
        try:
            msg = conn.recv()
        except EOFError:
            self._closing = True
            return
        what = msg[0]
        if what == "job":
            _, job_id, path, n, t0, started_tripped = msg
            jf = worker.JobFile(path, n, _JOB_LAYOUT, create=False)
            job = _Job(jf.arrays["ref"], t0, jf.arrays)
            job.id, job.file, job.started_tripped = job_id, jf, started_tripped
            self._queue.append(job)
        elif what == "estop":
            sv.latch_operator_stop(self.supervisor_state, msg[1])
        elif what == "snapshot":
            conn.send(("snapshot", self._stats()))
        elif what == "close":
            self._closing = True

    def _post(self, msg: tuple) -> None:
        try:
            self._conn.send(msg)
        except OSError:
            pass  # the child has gone; _reap says so

    def _pump_parent(self, timeout: float) -> None:
        """The runner: handle every message of the child waiting (or within ``timeout``)."""
        conn = self._conn
        if conn is None:
            return
        try:
            ready = conn.poll(timeout)
            while ready:
                self._handle(conn.recv())
                ready = self._conn is not None and conn.poll()
        except (EOFError, OSError):
            self._reap(block=True)

    def _handle(self, msg: tuple) -> None:
        """One message of the child."""
        what = msg[0]
        if what == "done":
            job = self._open_jobs.pop(msg[1], None)
            self._apply_state(msg[2])
            if job is not None:
                job.i, job.k_trip = msg[2]["i"], msg[2]["k_trip"]
                job.done.set()
        elif what in ("final", "snapshot"):
            self._apply_state(msg[1] if what == "final" else {
                "sv": self.supervisor_state, "rt_trip": self._rt_trip,
                "hold_left": self._hold_left, "lost": self._lost,
                "late_run": self._late_run, **msg[1]})
            self._snapshot_seen += 1
        elif what == "error":
            self._child_error = msg[1]

    def _reap(self, *, block: bool = False) -> bool:
        """True when the child has ended (and is reaped)."""
        if self._child is None:
            return True
        try:
            pid, _status = os.waitpid(self._child, 0 if block else os.WNOHANG)
        except ChildProcessError:
            pid = self._child
        if pid == 0:
            return False
        self._child = None
        conn, self._conn = self._conn, None
        if conn is not None:
            try:  # what it sent before it ended ("done", "final") still counts
                while conn.poll():
                    self._handle(conn.recv())
            except (EOFError, OSError):
                pass
            conn.close()
        for job in self._open_jobs.values():
            job.done.set()
        self._open_jobs.clear()
        return True

    def _stop_process(self) -> None:
        if self._child is None:
            return
        self._post(("close",))
        end = clock() + 5.0
        while self._child is not None and clock() < end:
            self._pump_parent(0.05)
            self._reap()
        if self._child is not None:  # it did not stop: it must not drive the box on
            os.kill(self._child, 9)
            self._reap(block=True)
        _restore_priority(self._main_policy)
        self._main_policy = None

    def _run_in_process(self, job: _Job, on_chunk: Any) -> None:
        if self._child is None and not self._lost and not self._started:
            self._start_process()
        if self._child is not None:
            self._pump_parent(0.0)
            self._reap()
        if self._child is None:
            if not self._lost:  # it ends only when the box is lost (or on a bug)
                raise IOError_("the real-time process stopped" + (
                    f": {self._child_error}" if self._child_error else ""), source="io_url")
            return
        self._open_jobs[job.id] = job
        self._post(("job", job.id, str(job.file.path), job.n, job.t0, job.started_tripped))
        dt = self.dt_s
        while True:
            self._pump_parent(0.5 if on_chunk is None else
                              min(0.5, max(0.01, job.step * dt / 2)))
            finished = job.done.is_set()
            k0 = job.k_chunk
            if finished:
                k1 = job.i
            elif self._ctl[worker.CTL_JOB_ID] == job.id:
                k1 = int(self._ctl[worker.CTL_JOB_I])
            else:
                k1 = k0
            if on_chunk is not None and (k1 - k0 >= job.step or (finished and k1 > k0)):
                self._chunk(job, k0, k1)
            if finished:
                break
            if self._reap():
                if self._lost:
                    break
                raise IOError_("the real-time process stopped" + (
                    f": {self._child_error}" if self._child_error else ""), source="io_url")

    def _drop_job_file(self, job: _Job) -> None:
        if job.file is not None:
            job.file.release()
            job.file.unlink()
            job.file = None

    def _request_snapshot(self) -> None:
        """Counters and statistics from the child, while it runs."""
        seen = self._snapshot_seen
        self._post(("snapshot",))
        end = clock() + 2.0
        while self._child is not None and self._snapshot_seen == seen and clock() < end:
            self._pump_parent(0.05)
            self._reap()

    # ------------------------------------------------------------------ paced, thread
    def _paced(self) -> None:
        try:
            self.scheduler = claim_realtime(WORKER_PRIORITY)
            self._paced_cycles()
        except BaseException as exc:  # hand it to the waiting run()
            jobs = list(self._queue) + ([self._current] if self._current is not None else [])
            for job in jobs:
                job.error = exc
                job.done.set()
            raise

    def _paced_cycles(self) -> None:
        T = self.dt_s
        k = self._seq
        job: _Job | None = None
        nb_ = 0               # bridged cycles since the last job ended
        bridge_t0 = self.time_s
        last = self._bridge[0].copy()  # reference row the bridge extrapolates from
        self._diag[:] = 0.0
        # the box has ticked since the reset: start on its newest frame (the plant sat at
        # rest, valves closed, so the controller's reset state still holds)
        while True:
            frame = self._recv()
            if frame is None:
                break
            if isinstance(frame, pr.SensorFrame) and frame.seq >= self._seq:
                self._take(frame, clock())
                self._seq = frame.seq
        k = self._seq
        have = True
        while not self._closing:
            if job is None and self._queue:
                job = self._current = self._queue.popleft()
                self._ctl[worker.CTL_JOB_ID] = job.id
                self._adopt_bridge(job, nb_)
                nb_ = 0
                if job.i >= job.n:  # the bridge outlasted the whole run
                    last = job.ref[job.n - 1].copy()
                    bridge_t0 = job.t0 + job.n * T
                    self._finish(job)
                    job = self._current = None
            # ---- wait for frame k
            expected = self._offset + (self._last_box_us * 1e-6) + (k - self._seq) * T
            if not have:
                frame, have = self._await_frame(k, expected, T)
                if self._lost:
                    since_ms = (clock() - self._last_frame_t) * 1e3
                    self._trip_io("box-lost", self._lost_detail(k, since_ms),
                                  job.t0 + job.i * T if job else bridge_t0 + nb_ * T, job,
                                  after_last_frame_ms=round(since_ms, 3),
                                  timeout_ms=LOST_AFTER_S * 1e3)
                    self._finish(job, all_jobs=True)
                    return
                if frame is not None and frame.seq > k:
                    # behind: the box has moved on (the samples in between ran on the
                    # held command); follow it
                    skipped = frame.seq - k
                    self._counts["deadline_misses"] += skipped
                    self._counts["late_frames"] += skipped
                    k = frame.seq
                    expected += skipped * T
            start = clock()
            if self._n_jitter < _STATS_CAPACITY:
                self._jitter[self._n_jitter] = abs(start - expected)
                self._n_jitter += 1
            # ---- the cycle
            if job is not None:
                t = job.t0 + job.i * T
                tripped = self._step(job, job.ref, job.i, t)
            else:
                # between two runs: go on along the last reference (Taylor, up to
                # BRIDGE_EXTRAPOLATE_S, then held); the next run adopts these cycles
                row = min(nb_, _BRIDGE_ROWS - 1)
                self._bridge_ref[row] = _extrapolate(last, (nb_ + 1) * T)
                t = bridge_t0 + nb_ * T
                tripped = self._step(None, self._bridge_ref, row, t, row)
                nb_ += 1
                self._counts["bridge_cycles"] += 1
            self._command(k, enable=not tripped)
            sent = clock()
            self._counts["cycles"] += 1
            late = sent > expected + DEADLINE_FRACTION * T
            if late:
                self._counts["deadline_misses"] += 1
            if self._last_status & pr.ST_CMD_LATE:
                late = True
            self._late_run = self._late_run + 1 if late else 0
            if self._last_status & pr.ST_SAFE and not tripped:
                self._trip_io("box-safe-state", "the I/O box closed its valves on its own "
                              "(status SAFE" + (", watchdog" if self._last_status
                                                & pr.ST_WATCHDOG else "") + ")", t + T, job)
            elif self._late_run >= self.late_streak_limit and not tripped:
                rtt = self._rtt[self._n_rtt - 1] * 1e3 if self._n_rtt else float("nan")
                self._trip_io("late-cycles", f"{self._late_run} late cycles in a row (the "
                              f"command reached the box after its next sample or left after "
                              f"{DEADLINE_FRACTION * T * 1e3:g} ms); last round trip "
                              f"{rtt:.2f} ms, cycle {T * 1e3:g} ms", t + T, job)
            if job is not None:
                self._ctl[worker.CTL_JOB_I] = job.i
            if self._in_child:  # after the command has left: messages from the runner
                self._pump_child(k)
            if job is not None and (job.i >= job.n or (self.tripped and self._hold_left <= 0)):
                last = job.ref[job.i - 1].copy()
                bridge_t0 = job.t0 + job.i * T
                self._finish(job)
                job = self._current = None
            k += 1
            have = False
        self._finish(job, all_jobs=True)

    def _adopt_bridge(self, job: _Job, nb_: int) -> None:
        """The cycles run between two jobs become the first rows of the new one."""
        m = min(nb_, job.n, _BRIDGE_ROWS)
        if m == 0:
            return
        job.sensors[:m] = self._bridge_sensors[:m]
        job.u[:m] = self._bridge_u[:m]
        job.diag[:m] = self._bridge_diag[:m]
        job.ev[:m] = self._bridge_ev[:m]
        job.ref[:m] = self._bridge_ref[:m]  # what was applied: the extrapolation
        job.i = m
        if self._bridge_trip_row is not None and self._bridge_trip_row < m \
                and not job.started_tripped:
            job.k_trip = self._bridge_trip_row
        self._bridge_trip_row = None
        self._counts["bridge_cycles_adopted"] += m

    def _finish(self, job: _Job | None, *, all_jobs: bool = False) -> None:
        if job is not None:
            self._job_done(job)
        while all_jobs and self._queue:
            self._job_done(self._queue.popleft())

    def _job_done(self, job: _Job) -> None:
        if not self._in_child:
            job.done.set()
            return
        self._ctl[worker.CTL_JOB_ID] = -1.0
        self._conn.send(("done", job.id, self._shared_state(job)))
        job.file.release()

    def _lost_detail(self, k: int, since: float) -> str:
        return (f"the I/O box at {self.url} stopped answering at sample {k}: no frame for "
                f"{since:.1f} ms" + (" (its port is closed)" if self._refused else "")
                + f"; detected {since:.1f} ms after its last frame")

    def _await_frame(self, k: int, expected: float, T: float) -> tuple[pr.SensorFrame | None,
                                                                         bool]:
        """Wait for sensor frame ``k`` (or newer) until ``expected + LATE_FRACTION T``."""
        self._refused = False
        wait_until(expected - 150e-6)
        limit = expected + LATE_FRACTION * T
        newest = None
        while True:
            frame = self._recv()
            if self._lost:
                self._refused = True
                return None, False
            if isinstance(frame, pr.SensorFrame):
                if frame.seq < k:
                    self._counts["late_frames"] += 1
                    continue
                self._take(frame, clock())
                self._seq = frame.seq
                newest = frame
                # drain: a newer one may be waiting too
                continue
            if frame is not None:
                continue
            now = clock()
            if newest is not None:
                return newest, True
            if now > limit:
                self._counts["lost_frames"] += 1
                if now - self._last_frame_t > LOST_AFTER_S:
                    self._lost = True
                    return None, False
                return None, True  # hold the last readings for this cycle

    # ------------------------------------------------------------------ report, close
    def report(self) -> dict[str, Any]:
        """The ``realtime`` summary: counts, jitter and round-trip percentiles."""
        if self._child is not None:
            self._request_snapshot()
        c = self._counts
        late_b, lost_b, bad_b = self._box_counters
        return {
            "io": self.url,
            "mode": "lock-step" if self.lockstep else "paced",
            "box_rig": self.ack.rig_id,
            "rate_hz": round(self.ack.rate_hz, 6),
            "cycles": int(c["cycles"]),
            "deadline_misses": int(c["deadline_misses"]),
            "late_frames": int(c["late_frames"] + late_b),
            # lock-step: a resent command whose first answer never came
            "lost_frames": int(c["lost_frames"] + lost_b
                               + max(0, c["resent"] - c["late_answers"])),
            "malformed_frames": int(c["malformed"] + bad_b),
            "stale_frames": int(c["stale"]),
            "bridge_cycles": int(c["bridge_cycles"]),
            "resent_commands": int(c["resent"]),
            "cycle_jitter_us": (percentiles_us(self._jitter[:self._n_jitter])
                                if not self.lockstep else
                                {"p50": None, "p99": None, "max": None}),
            "round_trip_us": percentiles_us(self._rtt[:self._n_rtt]),
            "late_streak_limit": self.late_streak_limit,
            "scheduler": dict(self.scheduler),
            "evaluation_channel": self.evaluation,
        }

    def close(self) -> None:
        """Stop the worker, say BYE (the box closes its valves), restore the GC."""
        self._stop_worker()
        if not self._lost:
            self._send(pr.encode_bye(self.session))
        self.sock.close()
        if self._gc_was_enabled:
            gc.enable()


class RemotePlant:
    """What ``run --io URL`` hands the runner: loops against the box, and their report."""

    def __init__(self, url: str, *, late_streak: int = DEFAULT_LATE_STREAK,
                 connect_timeout_s: float = 5.0):
        self.url = url
        self.late_streak = late_streak
        self.connect_timeout_s = connect_timeout_s
        self.loops: list[RemoteLoop] = []

    def closed_loop(self, controller: Any, *, nominal: RigParams, supervise: bool = True,
                    hold_s: float = DEFAULT_HOLD_S) -> RemoteLoop:
        loop = RemoteLoop(self.url, controller, nominal=nominal, supervise=supervise,
                          hold_s=hold_s, late_streak=self.late_streak,
                          connect_timeout_s=self.connect_timeout_s)
        self.loops.append(loop)
        return loop

    def identify_valves(self, nominal: RigParams) -> Any:
        """The valve map identified on the box, through the link (its own session)."""
        from tumourmimic.realtime.identify import identify_over_link

        return identify_over_link(self.url, nominal, error=IOError_).valve_map

    def report(self) -> dict[str, Any]:
        """Summary entries: ``realtime`` and the ``error_basis`` of a remote run."""
        if not self.loops:
            return {}
        loop = self.loops[-1]
        basis = ("end-effector |r_true - r_ref| from the true state the simulated I/O box "
                 "sends on its evaluation channel" if loop.evaluation else
                 "end-effector |r_meas - r_ref| from the SENSOR readings: the I/O box has no "
                 "evaluation channel (a real rig), so the true state is unknown")
        return {"realtime": loop.report(), "error_basis": basis}

    def close(self) -> None:
        for loop in self.loops:
            loop.close()


