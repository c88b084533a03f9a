r"""The digital twin as the rig's I/O box: the plant behind the UDP protocol.

Plant side only (this module imports nothing of the controller). :class:`SimulatedPlant`
steps the twin exactly as the offline closed loop
(:class:`tumourmimic.experiment.closed_loop.ClosedLoop`) does, sample by sample:

.. code-block:: text

    apply_param_faults(faults, t_k, base, params)
    apply_valve_faults(faults, t_k, u_k, u_valve)
    advance_contacts(state, u_valve, params, T, n_sub, ...)      # RK4, u held over T
    read_sensors(state, params, noise_{k+1}, sensors)            # one noise row per reading
    apply_sensor_faults(faults, t_k + T, params, sensors)

with the same seeded noise stream (rows of 7 standard normals drawn in blocks of 1024
from ``numpy.random.default_rng(seed)``; one row at each reset, one per sample), the
same parameter mismatch (:func:`~tumourmimic.rig.mismatch.apply_mismatch` with the seed)
and the same faults, so a lock-step session reproduces the offline loop bit for bit.

:class:`IOBox` serves it (``tumourmimic twin serve``): paced by the wall clock at the
sample rate, or in lock-step one sample per command frame; a watchdog closes every valve
when no valid command arrives for :data:`DEFAULT_WATCHDOG_S`; ``latency_s`` and ``loss``
inject transport faults. ``docs/io-protocol.md`` describes the protocol.
"""

from __future__ import annotations

import collections
import select
import socket
import sys
from collections.abc import Callable, Sequence

import numpy as np

from tumourmimic.realtime import protocol as pr
from tumourmimic.realtime.scheduler import SPIN_S, claim_realtime, clock
from tumourmimic.rig import kinematics
from tumourmimic.rig.params import N_CYLINDERS, RigParams
from tumourmimic.rig.ports import N_SENSORS, N_VALVE_INPUTS
from tumourmimic.twin import _kernels as tk
from tumourmimic.twin import faults as fl
from tumourmimic.twin.faults import FaultSpec
from tumourmimic.twin.model import equilibrium_state
from tumourmimic.twin.plant import DEFAULT_STEP_S

#: Watchdog: no valid command frame for this long closes every valve, s.
DEFAULT_WATCHDOG_S = 5e-3
#: Onset of a ``--fault`` given without ``@TIME_S``: 2 s after a one-period (4 s) lead-in,
#: where ``tumourmimic run`` puts it for the default motion; s after the reset.
DEFAULT_FAULT_ONSET_S = 6.0
#: SCHED_FIFO priority of a paced box (above the host loop's: the plant's clock first).
BOX_PRIORITY = 20
_N_NOISE = 7
_NOISE_BLOCK = 1024
_RING = 256


class SimulatedPlant:
    """The twin on its true rig, stepped one control sample at a time.

    Parameters
    ----------
    true_params : RigParams
        The twin's true rig (mismatch already applied).
    seed : int
        Sensor-noise seed.
    sensor_noise : bool
    faults : sequence of FaultSpec
        Onsets in s from the reset (None: :data:`DEFAULT_FAULT_ONSET_S`).
    dt_s, step_s : float, s
        Control period and RK4 step.
    """

    def __init__(self, true_params: RigParams, *, seed: int = 0, sensor_noise: bool = True,
                 faults: Sequence[FaultSpec] = (), dt_s: float = 1e-3,
                 step_s: float = DEFAULT_STEP_S):
        self.true_params = true_params
        self.seed = int(seed)
        self.sensor_noise = bool(sensor_noise)
        self.faults = tuple(f.at(DEFAULT_FAULT_ONSET_S) for f in faults)
        self.dt_s = float(dt_s)
        self.n_sub = max(1, round(self.dt_s / step_s))
        self._base = tk.pack_params(true_params)
        self._params = self._base.copy()
        self._fault_table = fl.pack_faults(self.faults)
        self.state = np.zeros((N_CYLINDERS, tk.NSTATE))
        self._work = np.empty((5, N_CYLINDERS, tk.NSTATE))
        self._v_before = np.empty(N_CYLINDERS)
        self.contact = np.zeros((2, N_CYLINDERS))
        self.sensors = np.zeros(N_SENSORS)
        self.u_valve = np.zeros(N_VALVE_INPUTS)
        self._u = np.zeros(N_VALVE_INPUTS)
        self.evaluation = np.zeros(pr.N_EVAL)
        self.k = 0
        self.reseed()

    def reseed(self) -> None:
        """Start the noise stream over from the seed."""
        self._rng = np.random.default_rng(self.seed)
        self._noise = np.zeros((0, _N_NOISE))
        self._next = 0
        self._zeros = np.zeros(_N_NOISE)

    def _noise_row(self) -> np.ndarray:
        if not self.sensor_noise:
            return self._zeros
        if self._next >= self._noise.shape[0]:
            self._noise = self._rng.standard_normal((_NOISE_BLOCK, _N_NOISE))
            self._next = 0
        row = self._noise[self._next]
        self._next += 1
        return row

    def reset(self) -> np.ndarray:
        """At rest at home, pressures balancing the load, faults re-armed; the readings."""
        self.state[:] = equilibrium_state(self.true_params)
        for i in range(N_CYLINDERS):  # every piston released
            self._base[tk.cylinder_offset(i) + tk.TC_CLAMPED] = 0.0
        self._params[:] = self._base
        self._fault_table = fl.pack_faults(self.faults)
        self.contact[0] = 0.0
        self.contact[1] = -1.0
        self.u_valve[:] = 0.0
        self.k = 0
        tk.read_sensors(self.state, self._params, self._noise_row(), self.sensors)
        fl.apply_sensor_faults(self._fault_table, 0.0, self._params, self.sensors)
        self._fill_evaluation()
        return self.sensors

    @property
    def pistons_held(self) -> bool:
        return bool(self._base[tk.cylinder_offset(0) + tk.TC_CLAMPED])

    def hold_pistons(self, hold: bool) -> None:
        """Block (True) or release (False) the three pistons where they are.

        As :meth:`tumourmimic.twin.plant.Twin.clamp_piston` and ``release_piston`` (what
        the offline identification calls): a clamp stops the piston and its bristles and
        reads the sensors (one noise row per cylinder), so that an identification over
        the link in lock-step draws the same noise stream as the offline one.
        """
        for i in range(N_CYLINDERS):
            flag = tk.cylinder_offset(i) + tk.TC_CLAMPED
            self._base[flag] = self._params[flag] = 1.0 if hold else 0.0
            if hold:
                self.state[i, tk.V] = 0.0
                self.state[i, tk.Z] = 0.0
                tk.read_sensors(self.state, self._params, self._noise_row(), self.sensors)

    def step(self, u: np.ndarray) -> np.ndarray:
        """Hold the valve inputs ``u`` (6,) over one sample; the readings after it."""
        t = self.k * self.dt_s
        self._u[:] = u
        fl.apply_param_faults(self._fault_table, t, self._base, self._params)
        fl.apply_valve_faults(self._fault_table, t, self._u, self.u_valve)
        tk.advance_contacts(self.state, self.u_valve, self._params, self.dt_s, self.n_sub,
                            self._work, self._v_before, self.contact)
        tk.read_sensors(self.state, self._params, self._noise_row(), self.sensors)
        fl.apply_sensor_faults(self._fault_table, t + self.dt_s, self._params, self.sensors)
        self.k += 1
        self._fill_evaluation()
        return self.sensors

    def _fill_evaluation(self) -> None:
        ev = self.evaluation
        for i in range(N_CYLINDERS):
            ev[pr.EVAL_X + i] = self.state[i, tk.X]
            ev[pr.EVAL_V + i] = self.state[i, tk.V]
            ev[pr.EVAL_P + 2 * i] = self.state[i, tk.P_A]
            ev[pr.EVAL_P + 2 * i + 1] = self.state[i, tk.P_B]
        ev[pr.EVAL_R:pr.EVAL_R + 3] = kinematics.end_effector_from_cylinders(
            ev[pr.EVAL_X:pr.EVAL_X + 3], self.true_params.geometry)
        ev[pr.EVAL_U:pr.EVAL_U + 6] = self.u_valve

    def warm_up(self) -> None:
        """Compile (or load) every kernel once, then start the noise stream over."""
        self.reset()
        self.step(np.zeros(N_VALVE_INPUTS))
        self.reseed()

    @property
    def fault_armed(self) -> bool:
        return bool(self.faults)


class IOBox:
    """The simulated I/O box: one client session at a time over UDP.

    Parameters
    ----------
    plant : SimulatedPlant
    sock : socket.socket
        A bound UDP socket.
    lockstep : bool
        Advance one sample per command frame (deterministic) instead of the wall clock.
    watchdog_s : float, s
        Paced: no valid command for this long closes every valve until a new HELLO.
        (Lock-step: the plant does not move without commands, so there is no watchdog.)
    latency_s : float, s
        Every sensor frame leaves this much later (fault test).
    loss : float
        Fraction of sensor frames and of command frames dropped (fault test).
    realtime : bool
        Paced: serve from the first core with SCHED_FIFO where allowed
        (:func:`~tumourmimic.realtime.scheduler.claim_realtime`).
    rig_id : str
        Sent in the handshake.
    evaluation : bool
        Send the evaluation block (the true state); False: behave as a real rig, whose
        host scores the run on the sensors.
    log : callable
        One line per event (session, watchdog).
    """

    def __init__(self, plant: SimulatedPlant, sock: socket.socket, *, lockstep: bool = False,
                 watchdog_s: float = DEFAULT_WATCHDOG_S, latency_s: float = 0.0,
                 loss: float = 0.0, rig_id: str = "", loss_seed: int = 12345,
                 log: Callable[[str], None] | None = None, realtime: bool = False,
                 evaluation: bool = True):
        self.plant = plant
        self.evaluation = bool(evaluation)
        self.sock = sock
        self.sock.setblocking(False)
        self.lockstep = bool(lockstep)
        self.watchdog_s = float(watchdog_s)
        self.latency_s = float(latency_s)
        self.loss = float(loss)
        self.rig_id = rig_id
        self._loss_rng = np.random.default_rng(loss_seed)
        self.log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self.period_s = plant.dt_s
        #: Paced: pin the serving thread to the first core and ask for SCHED_FIFO.
        self.realtime = bool(realtime)
        self.scheduler: dict[str, object] = {"cpu": None, "sched_fifo": False}
        self._t_origin = clock()
        self._rx = bytearray(pr.MAX_DATAGRAM + 1)
        self._tx = bytearray(pr.SENSOR_EVAL_SIZE)
        self._delayed: collections.deque[tuple[float, bytes]] = collections.deque()
        self.session: int | None = None
        self.client: tuple | None = None
        self.stats = {"malformed": 0, "stale": 0, "late_cmds": 0, "lost_cmds": 0,
                      "watchdog_trips": 0, "sessions": 0, "dropped_out": 0, "dropped_in": 0}
        self._clear_session_state()

    # ------------------------------------------------------------------ helpers
    def _us(self, t: float) -> int:
        return max(0, round((t - self._t_origin) * 1e6))

    def _clear_session_state(self) -> None:
        self.k = 0
        self.safe = True
        self.watchdog_fired = False
        self.enabled = False
        self.u_hold = np.zeros(N_VALVE_INPUTS)
        self._u_next: np.ndarray | None = None
        self._stepped = False
        self._cmd_late = False
        self._last_cmd_seq = -1
        self._last_cmd_t = 0.0
        self._armed = False
        self._sent_t = np.zeros(_RING)
        self._applied_seq = pr.NO_SEQ
        self._rtt_us = 0
        self._next_rtt_us = 0
        self._last_frame = b""

    def _status(self, missing: bool) -> int:
        s = 0
        if self.safe:
            s |= pr.ST_SAFE
        if self.watchdog_fired:
            s |= pr.ST_WATCHDOG
        if self._cmd_late:
            s |= pr.ST_CMD_LATE
        if missing:
            s |= pr.ST_CMD_MISSING
        if self.lockstep:
            s |= pr.ST_LOCKSTEP
        if self.plant.fault_armed:
            s |= pr.ST_FAULT_INJECTED
        if self.plant.pistons_held:
            s |= pr.ST_PISTONS_HELD
        return s

    def _send_sensor(self, t_sample: float, missing: bool = False) -> None:
        st = self.stats
        n = pr.encode_sensor_into(
            self._tx, self.session or 0, self.k, self._us(t_sample), self._status(missing),
            self._applied_seq, self._rtt_us, st["late_cmds"], st["lost_cmds"],
            st["malformed"], self._us(self._last_cmd_t) if self._armed else 0,
            self.plant.sensors, self.plant.evaluation if self.evaluation else None)
        frame = bytes(self._tx[:n])
        self._last_frame = frame
        self._sent_t[self.k % _RING] = clock()
        if self.loss > 0.0 and self._loss_rng.random() < self.loss:
            st["dropped_out"] += 1
            return
        if self.latency_s > 0.0:
            self._delayed.append((clock() + self.latency_s, frame))
            return
        self._sendto(frame)

    def _sendto(self, frame: bytes) -> None:
        try:
            self.sock.sendto(frame, self.client)
        except OSError:
            pass  # the client went away; its watchdog and ours handle that

    def _flush_delayed(self, now: float) -> None:
        while self._delayed and self._delayed[0][0] <= now:
            self._sendto(self._delayed.popleft()[1])

    def _start(self, hello: pr.Hello, addr: tuple, now: float) -> None:
        restart = bool(hello.flags & pr.HELLO_RESTART) and hello.session == self.session
        if not restart:
            self.plant.reseed()
            self.stats["sessions"] += 1
            self.log(f"session {hello.session:#010x} from {addr[0]}:{addr[1]}")
        self.session = hello.session
        self.client = addr
        self._clear_session_state()
        self._delayed.clear()
        self.safe = False
        self.enabled = True
        self.plant.reset()
        caps = ((pr.CAP_EVALUATION if self.evaluation else 0) | pr.CAP_SIMULATED
                | pr.CAP_HOLD_PISTONS
                | (pr.CAP_LOCKSTEP if self.lockstep else 0))
        ack = pr.encode_hello_ack(hello.session, capabilities=caps,
                                  period_ns=round(self.period_s * 1e9),
                                  watchdog_us=0 if self.lockstep else round(self.watchdog_s * 1e6),
                                  rig_id=self.rig_id, box_time_us=self._us(now),
                                  n_eval=pr.N_EVAL if self.evaluation else 0)
        self._sendto(ack)
        self._last_cmd_t = now
        self._send_sensor(now)

    # ------------------------------------------------------------------ receiving
    def _receive(self, now: float) -> bool:
        """Read and handle one datagram if there is one; False when none was waiting."""
        try:
            n, addr = self.sock.recvfrom_into(self._rx)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            return True  # e.g. ICMP from a client that went away
        frame, _why = pr.decode(self._rx, n)
        if frame is None:
            self.stats["malformed"] += 1
            return True
        if isinstance(frame, pr.Hello):
            self._start(frame, addr, now)
            return True
        if self.session is None or frame.session != self.session or addr != self.client:
            self.stats["stale"] += 1
            return True
        if isinstance(frame, pr.Bye):
            self.log(f"session {self.session:#010x} closed by the client; valves closed")
            self.session = None
            self._clear_session_state()
            return True
        if isinstance(frame, pr.CommandFrame):
            if self.loss > 0.0 and self._loss_rng.random() < self.loss:
                self.stats["dropped_in"] += 1
                return True
            self._command(frame, now)
            return True
        self.stats["stale"] += 1  # a box-to-host frame sent to the box
        return True

    def _command(self, cmd: pr.CommandFrame, now: float) -> None:
        if self.watchdog_fired:
            return  # ignored until a new HELLO
        seq = cmd.seq
        if seq > self.k or seq <= self._last_cmd_seq:
            if self.lockstep and seq == self.k - 1 and seq == self._last_cmd_seq:
                self._sendto(self._last_frame)  # the host missed our frame: send it again
            self.stats["stale"] += 1
            return
        if seq > self._last_cmd_seq + 1 and self._last_cmd_seq >= 0:
            self.stats["lost_cmds"] += seq - self._last_cmd_seq - 1
        self._last_cmd_seq = seq
        self._last_cmd_t = now
        self._armed = True
        rtt = max(0, round((now - float(self._sent_t[seq % _RING])) * 1e6))
        u = np.asarray(cmd.u) if cmd.flags & pr.CMD_ENABLE else np.zeros(N_VALVE_INPUTS)
        self.enabled = bool(cmd.flags & pr.CMD_ENABLE)
        hold = bool(cmd.flags & pr.CMD_HOLD_PISTONS)
        if hold != self.plant.pistons_held:  # from this interval on
            self.plant.hold_pistons(hold)
        if self.lockstep:
            self._applied_seq, self._rtt_us = seq, rtt
            self.plant.step(u)
            self.k += 1
            self._send_sensor(now)
            return
        if seq == self.k:
            # integrate the interval [t_k, t_k+1) with u_k now, not at the tick: the
            # state at t_k+1 is the same, and at the tick only the frame is left to send,
            # so the box's computing time does not delay its sensor frames
            self._u_next = u
            self._next_rtt_us = rtt
            if not self.safe:
                self.plant.step(u)
                self._stepped = True
        else:  # answers an older frame: late, but the newest command wins
            self.stats["late_cmds"] += 1
            self._cmd_late = True
            self.u_hold = u
            self._applied_seq, self._rtt_us = seq, rtt

    # ------------------------------------------------------------------ serving
    def serve(self, until: Callable[[], bool] | None = None) -> None:
        """Serve until ``until()`` is true (checked at least every 0.1 s) or forever."""
        if self.lockstep:
            self._serve_lockstep(until)
        else:
            self._serve_paced(until)

    def _serve_lockstep(self, until: Callable[[], bool] | None) -> None:
        while until is None or not until():
            ready, _, _ = select.select([self.sock], [], [], 0.1)
            now = clock()
            while ready and self._receive(now):
                now = clock()

    def _serve_paced(self, until: Callable[[], bool] | None) -> None:
        if self.realtime:
            self.scheduler = claim_realtime(BOX_PRIORITY, core=0)
        T = self.period_s
        tick = clock() + T
        while until is None or not until():
            if self.session is None:
                ready, _, _ = select.select([self.sock], [], [], 0.1)
                now = clock()
                while ready and self._receive(now):
                    now = clock()
                tick = clock() + T
                continue
            # wait for the next tick, taking commands as they come
            while True:
                # take every waiting datagram before judging the watchdog: after a stall of
                # the box itself the client's commands are in the socket, not missing
                while self._receive(clock()):
                    pass
                now = clock()
                self._flush_delayed(now)
                self._check_watchdog(now)
                if now >= tick or self.session is None:
                    break
                wake = tick
                if self._armed and not self.safe:
                    wake = min(wake, self._last_cmd_t + self.watchdog_s)
                if self._delayed:
                    wake = min(wake, self._delayed[0][0])
                rest = wake - now - SPIN_S
                if rest > 0.0:
                    ready, _, _ = select.select([self.sock], [], [], rest)
                    if ready:
                        while self._receive(clock()):
                            pass
                else:
                    self._receive(now)
            if self.session is None:
                continue
            # the tick: integrate the interval that just ended, read, send
            missing = False
            if self._stepped:  # the command came in time: the interval is integrated
                self.u_hold = self._u_next
                self._applied_seq, self._rtt_us = self.k, self._next_rtt_us
                self._cmd_late = False
            else:
                if self.safe:
                    u = np.zeros(N_VALVE_INPUTS)
                else:
                    u = self.u_hold
                    missing = self._armed and not self._cmd_late
                self.plant.step(u)
            self._u_next = None
            self._stepped = False
            self.k += 1
            self._send_sensor(tick, missing)
            self._cmd_late = False if missing else self._cmd_late
            tick += T
            now = clock()
            if now - tick > 10 * T:  # the box itself stalled: restart the schedule
                tick = now + T

    def _check_watchdog(self, now: float) -> None:
        if (self._armed and not self.safe and self.session is not None
                and now - self._last_cmd_t > self.watchdog_s):
            self.safe = True
            self.watchdog_fired = True
            self.stats["watchdog_trips"] += 1
            self.log(f"watchdog: no valid command for {self.watchdog_s * 1e3:g} ms (last at "
                     f"box time {self._us(self._last_cmd_t) / 1e6:.6f} s, sample "
                     f"{self._last_cmd_seq}); all valves closed; waiting for a new HELLO")


def open_socket(host: str, port: int) -> socket.socket:
    """A UDP socket bound to ``host:port`` (0: any free port)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    sock.bind((host, port))
    return sock


def rig_identity(rig: RigParams) -> str:
    """A short id of the rig for the handshake: its name and a hash of its parameters."""
    import hashlib

    digest = hashlib.sha256(repr(rig).encode("utf-8")).hexdigest()[:8]
    return f"{rig.name[:23]}#{digest}"


