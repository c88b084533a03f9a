r"""The valve identification over the I/O link: the offline experiment as command frames.

:class:`LinkPlant` is the identification's :class:`~tumourmimic.control.identification.Plant`
behind the UDP protocol, so :func:`~tumourmimic.control.identification.identify_valves`
runs the same blocked-piston sweeps against the box that it runs on the twin offline:

.. code-block:: text

    reset()            HELLO (RESTART)     -> box: plant at rest at home; SENSOR 0
    hold_pistons(h)    CMD_HOLD_PISTONS set (or cleared) in the following commands
    advance(u, T)      COMMAND k (u)       -> box holds u over [t_k, t_k+1); SENSOR k+1

The box must offer ``CAP_HOLD_PISTONS`` (the simulated box clamps its pistons as the
twin's ``clamp_piston`` does; a rig needs piston clamps it can engage) and confirm it
with ``ST_PISTONS_HELD``. In lock-step, over loopback, the identified map equals the
offline one of the same seed. Paced, the calling thread runs the sweeps on the wall clock
(on a core of its own and with SCHED_FIFO where allowed, restored afterwards), waiting
for each frame in ``select``; a held input whose command misses a sample is simply held
one sample longer by the box.
"""

from __future__ import annotations

import os
import select
import socket
from typing import Any

import numpy as np

from tumourmimic.realtime import protocol as pr
from tumourmimic.realtime.handshake import handshake
from tumourmimic.realtime.scheduler import claim_realtime, clock
from tumourmimic.rig.ports import N_VALVE_INPUTS

#: Lock-step: resend a command left unanswered this long, s.
RESEND_S = 5e-3
#: No answer for this long (lock-step) or no frame (paced) ends the identification, s.
LOST_AFTER_S = 2.0


class LinkPlant:
    """The box at ``url`` as the identification's plant (one session of its own).

    Parameters
    ----------
    url : str
        ``udp://HOST:PORT``.
    dt_s : float, s
        The identification's sample time: the box must sample at this rate.
    error : type
        Exception raised (with ``source="io_url"``) when the link fails.
    activity : str
        What drives the box (``"valve identification"``, ``"commissioning"``): the
        messages name it.
    """

    def __init__(self, url: str, *, dt_s: float, error: type[Exception],
                 connect_timeout_s: float = 5.0, activity: str = "valve identification"):
        host, port = pr.parse_url(url)
        self.url = url
        self.activity = activity
        self.dt_s = float(dt_s)
        self._error = error
        self.sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET,
                                  socket.SOCK_DGRAM)
        try:
            self.sock.connect((host, port))
        except OSError as exc:
            self.sock.close()
            raise self._fail(f"cannot reach {url}: {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        self.session = int.from_bytes(os.urandom(4), "little") or 1
        self._rx = bytearray(pr.MAX_DATAGRAM + 1)
        self._tx = bytearray(pr.COMMAND_SIZE)
        self._u = np.zeros(N_VALVE_INPUTS)
        self._hold = False
        self._heartbeat = 0
        self.counts = {"samples": 0, "late_frames": 0, "resent": 0}
        self._policy: tuple[int, int] | None = None
        self._affinity: set[int] | None = None
        try:
            self.ack = self._hello(0, connect_timeout_s)
            if round(self.ack.period_ns) != round(self.dt_s * 1e9):
                raise self._fail(f"the box samples at {self.ack.rate_hz:g} Hz, the "
                                 f"{activity} at {1.0 / self.dt_s:g} Hz")
            if not self.ack.capabilities & pr.CAP_HOLD_PISTONS:
                raise self._fail(f"the box cannot hold the pistons, which the {activity} "
                                 "needs" + (": identify with the pistons clamped on the rig "
                                            "and give the map with `valve_map` FILE"
                                            if activity == "valve identification" else ""))
        except BaseException:
            self.sock.close()
            raise
        self.lockstep = bool(self.ack.capabilities & pr.CAP_LOCKSTEP)
        if not self.lockstep:
            self._claim()

    def _fail(self, text: str) -> Exception:
        return self._error(text, source="io_url")

    # ------------------------------------------------------------------ transport
    def _recv(self) -> pr.Frame | None:
        try:
            n = self.sock.recv_into(self._rx)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError as exc:
            raise self._fail(f"the I/O box at {self.url} stopped answering during the "
                             f"{self.activity}: {exc.strerror or exc}") from None
        frame, _why = pr.decode(self._rx, n)
        if frame is None or frame.session != self.session:
            return None
        return frame

    def _hello(self, flags: int, timeout_s: float) -> pr.HelloAck:
        def send(data: bytes) -> None:
            try:
                self.sock.send(data)
            except OSError:
                pass  # nothing listens (yet): try again

        def recv() -> pr.Frame | None:
            try:
                return self._recv()
            except Exception:  # refused while nothing listens: keep trying until the end
                return None

        ack, self._frame, _t = handshake(self.sock, pr.encode_hello(self.session, flags),
                                         send, recv, timeout_s, self.url, self._error)
        return ack

    def _send_command(self) -> None:
        self._heartbeat ^= 1
        flags = (pr.CMD_ENABLE | (pr.CMD_HEARTBEAT if self._heartbeat else 0)
                 | (pr.CMD_HOLD_PISTONS if self._hold else 0))
        pr.encode_command_into(self._tx, self.session, self._frame.seq, flags,
                               self._frame.box_time_us, self._u)
        try:
            self.sock.send(self._tx)
        except BlockingIOError:
            pass
        except OSError as exc:
            raise self._fail(f"the I/O box at {self.url} stopped answering during the "
                             f"{self.activity}: {exc.strerror or exc}") from None

    # ------------------------------------------------------------------ Plant
    def reset(self) -> np.ndarray:
        """Restart the box's plant at rest at home (pistons released); the readings."""
        self._hold = False
        self._hello(pr.HELLO_RESTART, 5.0)
        return np.array(self._frame.readings)

    def hold_pistons(self, hold: bool) -> None:
        """Block or release the pistons from the next sample on (``CMD_HOLD_PISTONS``)."""
        self._hold = bool(hold)

    def advance(self, u6: np.ndarray, dt_s: float) -> np.ndarray:
        """Hold ``u6`` over one sample (``dt_s`` must be the box's period); the readings."""
        if abs(dt_s - self.dt_s) > 1e-12:
            raise self._fail(f"the box advances {self.dt_s * 1e3:g} ms per sample, "
                             f"not {dt_s * 1e3:g} ms")
        self._u[:] = u6
        seq = self._frame.seq
        self._send_command()
        sent = clock()
        resend = sent + RESEND_S
        newest: pr.SensorFrame | None = None
        while True:
            frame = self._recv()
            if isinstance(frame, pr.SensorFrame) and frame.seq > seq:
                if newest is not None:
                    self.counts["late_frames"] += 1
                newest = frame
                continue  # drain: paced, a newer one may be waiting
            if frame is not None:
                continue
            if newest is not None:
                break
            now = clock()
            if now - sent > LOST_AFTER_S:
                raise self._fail(f"the I/O box at {self.url} stopped answering during the "
                                 f"{self.activity} (no frame for {LOST_AFTER_S:g} s)")
            if self.lockstep and now > resend:
                self._send_command()
                self.counts["resent"] += 1
                resend = now + RESEND_S
            # wakes up when the frame comes (paced: within a sample)
            select.select([self.sock], [], [], max(0.0, resend - now) if self.lockstep
                          else 2.0 * self.dt_s)
        self._frame = newest
        self.counts["samples"] += 1
        if newest.status & pr.ST_SAFE:
            why = "watchdog" if newest.status & pr.ST_WATCHDOG else "safe state"
            raise self._fail(f"the I/O box closed its valves during the {self.activity} "
                             f"({why}, sample {newest.seq}): this host missed its commands "
                             "for the watchdog time" + (
                                 "; give an identified map with `valve_map` FILE"
                                 if self.activity == "valve identification" else ""))
        if self._hold and not newest.status & pr.ST_PISTONS_HELD and newest.cmd_seq >= seq \
                and newest.cmd_seq != pr.NO_SEQ:
            raise self._fail("the box did not confirm the pistons held (status bit "
                             "PISTONS_HELD)")
        return np.array(newest.readings)

    def close(self) -> None:
        """BYE (the box closes its valves), give back the scheduler, close the socket."""
        try:
            self.sock.send(pr.encode_bye(self.session))
        except OSError:
            pass
        self.sock.close()
        self._release()

    # ------------------------------------------------------------------ scheduling
    def _claim(self) -> None:
        try:
            self._affinity = os.sched_getaffinity(0)
            self._policy = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        except (AttributeError, OSError):
            self._affinity = self._policy = None
        self.scheduler = claim_realtime(10)

    def _release(self) -> None:
        try:
            if self._policy is not None:
                os.sched_setscheduler(0, self._policy[0], os.sched_param(self._policy[1]))
            if self._affinity is not None:
                os.sched_setaffinity(0, self._affinity)
        except (AttributeError, OSError):
            pass
        self._policy = self._affinity = None


def identify_over_link(url: str, nominal: Any, *, error: type[Exception],
                       settings: Any = None) -> Any:
    """The valve identification on the box at ``url``; its ``IdentificationResult``.

    ``settings``: :class:`~tumourmimic.control.identification.IdentificationSettings`
    (default: the offline identification's).
    """
    import gc
    from dataclasses import replace

    from tumourmimic.control.identification import (
        IdentificationSettings,
        fit_valve_map,
        run_sweeps,
    )

    settings = settings or IdentificationSettings()
    plant = LinkPlant(url, dt_s=settings.dt_s, error=error)
    # as identify_valves, but the session ends (BYE) before the fit, so that the box is not
    # left waiting for commands; no garbage-collector pause while the box is driven
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        info = {"plant": f"I/O box {url} ({plant.ack.rig_id})",
                "mode": "lock-step" if plant.lockstep else "paced"}
        sweeps, volumes = run_sweeps(plant, nominal, settings)
    finally:
        plant.close()
        if gc_was_enabled:
            gc.enable()
    result = fit_valve_map(sweeps, volumes, nominal, settings, info)
    simulated = sum(float(s.t_s[-1]) + settings.precondition_s for s in sweeps)
    return replace(result, simulated_s=simulated)
