r"""The rig's I/O protocol: UDP datagrams between the controller host and the I/O box.

Every datagram is little-endian and framed the same way (byte offsets from the start):

.. code-block:: text

    0   4s   magic b"TMIO"
    4   u8   protocol version (PROTOCOL_VERSION)
    5   u8   frame type (HELLO, HELLO_ACK, SENSOR, COMMAND, BYE)
    6   u16  length of the whole datagram in bytes, CRC included
    8   u32  session id (chosen by the host in HELLO, echoed by the box)
    12  u32  sequence number (SENSOR: sample index since the last reset; COMMAND: the
             sequence number of the sensor frame it answers)
    16  ...  payload of the type
    -4  u32  CRC-32 (zlib.crc32, IEEE 802.3 polynomial) of every byte before it

``docs/io-protocol.md`` gives the payloads, units, status bits, the handshake, the
watchdog and lock-step in the detail firmware needs. The decoders here never raise on
bad input: :func:`decode` returns ``(None, reason)`` for a malformed datagram (wrong
magic, version, type, length or CRC, non-finite numbers, valve inputs outside [-1, 1]),
so both sides can count it and drop it.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass

import numpy as np

MAGIC = b"TMIO"
PROTOCOL_VERSION = 1

HELLO, HELLO_ACK, SENSOR, COMMAND, BYE = 1, 2, 3, 4, 5
FRAME_TYPES = {HELLO: "HELLO", HELLO_ACK: "HELLO_ACK", SENSOR: "SENSOR", COMMAND: "COMMAND",
               BYE: "BYE"}

N_SENSORS = 9
N_VALVES = 6
#: Channel layout 1: the readings and valve inputs of ``tumourmimic.rig.ports``.
LAYOUT_PORTS = 1
#: Evaluation block: x_true (3, m), v_true (3, m/s), p_true (6, Pa abs), r_true (3, m),
#: u_applied (6, 1).
EVAL_X, EVAL_V, EVAL_P, EVAL_R, EVAL_U = 0, 3, 6, 12, 15
N_EVAL = 21

# HELLO flags
HELLO_RESTART = 1      # restart the plant within the session (the noise stream goes on)
# HELLO_ACK capability flags
CAP_LOCKSTEP = 1       # the box advances one sample per command frame
CAP_EVALUATION = 2     # sensor frames carry the evaluation block (true state)
CAP_SIMULATED = 4      # the plant is a simulation
CAP_HOLD_PISTONS = 8   # the box can block the pistons (valve identification)
# SENSOR status bits
ST_SAFE = 1            # all valves closed by the box (watchdog, disable or BYE)
ST_WATCHDOG = 2        # the watchdog fired; a new HELLO is needed to resume
ST_CMD_LATE = 4        # the command for the last interval arrived after its tick
ST_CMD_MISSING = 8     # no command for the last interval: the previous one was held
ST_LOCKSTEP = 16
ST_EVALUATION = 32     # this frame carries the evaluation block
ST_FAULT_INJECTED = 64  # simulated box: a fault injection is armed
ST_PISTONS_HELD = 128  # the pistons are blocked (CMD_HOLD_PISTONS)
# COMMAND flags
CMD_ENABLE = 1         # 0: close all valves whatever the inputs say
CMD_HEARTBEAT = 2      # toggles from one command frame to the next
CMD_HOLD_PISTONS = 4   # block the pistons where they are (a box with CAP_HOLD_PISTONS)

NO_SEQ = 0xFFFFFFFF

_HEADER = struct.Struct("<4sBBHII")
_CRC = struct.Struct("<I")
_HELLO = struct.Struct("<HHI")
_HELLO_ACK = struct.Struct("<HHIBBBBI32sQ")
_SENSOR = struct.Struct(f"<QIIIIIIQ{N_SENSORS}d")
_EVAL = struct.Struct(f"<{N_EVAL}d")
_COMMAND = struct.Struct(f"<IIQ{N_VALVES}d")

HEADER_SIZE = _HEADER.size
HELLO_SIZE = HEADER_SIZE + _HELLO.size + _CRC.size
HELLO_ACK_SIZE = HEADER_SIZE + _HELLO_ACK.size + _CRC.size
SENSOR_SIZE = HEADER_SIZE + _SENSOR.size + _CRC.size
SENSOR_EVAL_SIZE = SENSOR_SIZE + _EVAL.size
COMMAND_SIZE = HEADER_SIZE + _COMMAND.size + _CRC.size
BYE_SIZE = HEADER_SIZE + _CRC.size
#: Receive buffers are this large: anything longer is oversized (and malformed).
MAX_DATAGRAM = 2048


@dataclass(frozen=True)
class Hello:
    session: int
    flags: int = 0
    version: int = PROTOCOL_VERSION


@dataclass(frozen=True)
class HelloAck:
    session: int
    version: int
    capabilities: int
    period_ns: int
    n_sensors: int
    n_valves: int
    layout: int
    n_eval: int
    watchdog_us: int
    rig_id: str
    box_time_us: int

    @property
    def rate_hz(self) -> float:
        return 1e9 / self.period_ns


@dataclass(frozen=True)
class SensorFrame:
    session: int
    seq: int
    box_time_us: int
    status: int
    cmd_seq: int
    rtt_us: int
    late_cmds: int
    lost_cmds: int
    bad_frames: int
    last_cmd_us: int
    readings: tuple[float, ...]
    evaluation: tuple[float, ...] | None


@dataclass(frozen=True)
class CommandFrame:
    session: int
    seq: int
    flags: int
    echo_time_us: int
    u: tuple[float, ...]


@dataclass(frozen=True)
class Bye:
    session: int


Frame = Hello | HelloAck | SensorFrame | CommandFrame | Bye


def _finish(buf: bytearray | memoryview, size: int) -> None:
    _CRC.pack_into(buf, size - 4, zlib.crc32(memoryview(buf)[:size - 4]))


def _header(buf: bytearray, ftype: int, size: int, session: int, seq: int) -> None:
    _HEADER.pack_into(buf, 0, MAGIC, PROTOCOL_VERSION, ftype, size, session & 0xFFFFFFFF,
                      seq & 0xFFFFFFFF)


def encode_hello(session: int, flags: int = 0) -> bytes:
    buf = bytearray(HELLO_SIZE)
    _header(buf, HELLO, HELLO_SIZE, session, 0)
    _HELLO.pack_into(buf, HEADER_SIZE, PROTOCOL_VERSION, flags, 0)
    _finish(buf, HELLO_SIZE)
    return bytes(buf)


def encode_hello_ack(session: int, *, capabilities: int, period_ns: int, watchdog_us: int,
                     rig_id: str, box_time_us: int, n_eval: int) -> bytes:
    buf = bytearray(HELLO_ACK_SIZE)
    _header(buf, HELLO_ACK, HELLO_ACK_SIZE, session, 0)
    _HELLO_ACK.pack_into(buf, HEADER_SIZE, PROTOCOL_VERSION, capabilities, period_ns,
                         N_SENSORS, N_VALVES, LAYOUT_PORTS, n_eval, watchdog_us,
                         rig_id.encode("utf-8")[:32], box_time_us)
    _finish(buf, HELLO_ACK_SIZE)
    return bytes(buf)


def encode_bye(session: int) -> bytes:
    buf = bytearray(BYE_SIZE)
    _header(buf, BYE, BYE_SIZE, session, 0)
    _finish(buf, BYE_SIZE)
    return bytes(buf)


def encode_sensor_into(buf: bytearray, session: int, seq: int, box_time_us: int, status: int,
                       cmd_seq: int, rtt_us: int, late_cmds: int, lost_cmds: int,
                       bad_frames: int, last_cmd_us: int, readings: np.ndarray,
                       evaluation: np.ndarray | None = None) -> int:
    """Write a sensor frame into ``buf`` (at least :data:`SENSOR_EVAL_SIZE` bytes); its size.

    Counters saturate at 2^32 - 1; ``bad_frames`` counts the malformed datagrams the box
    received; times are µs of the box clock.
    """
    size = SENSOR_SIZE if evaluation is None else SENSOR_EVAL_SIZE
    if evaluation is not None:
        status |= ST_EVALUATION
    _header(buf, SENSOR, size, session, seq)
    c = 0xFFFFFFFF
    _SENSOR.pack_into(buf, HEADER_SIZE, box_time_us, status, cmd_seq & c, min(rtt_us, c),
                      min(late_cmds, c), min(lost_cmds, c), min(bad_frames, c), last_cmd_us,
                      *readings)
    if evaluation is not None:
        _EVAL.pack_into(buf, HEADER_SIZE + _SENSOR.size, *evaluation)
    _finish(buf, size)
    return size


def encode_sensor(session: int, seq: int, readings, evaluation=None, *, box_time_us: int = 0,
                  status: int = 0, cmd_seq: int = NO_SEQ, rtt_us: int = 0, late_cmds: int = 0,
                  lost_cmds: int = 0, bad_frames: int = 0, last_cmd_us: int = 0) -> bytes:
    buf = bytearray(SENSOR_EVAL_SIZE)
    n = encode_sensor_into(buf, session, seq, box_time_us, status, cmd_seq, rtt_us, late_cmds,
                           lost_cmds, bad_frames, last_cmd_us, readings, evaluation)
    return bytes(buf[:n])


def encode_command_into(buf: bytearray, session: int, seq: int, flags: int,
                        echo_time_us: int, u: np.ndarray) -> int:
    """Write a command frame into ``buf`` (at least :data:`COMMAND_SIZE` bytes); its size."""
    _header(buf, COMMAND, COMMAND_SIZE, session, seq)
    _COMMAND.pack_into(buf, HEADER_SIZE, flags, 0, echo_time_us, *u)
    _finish(buf, COMMAND_SIZE)
    return COMMAND_SIZE


def encode_command(session: int, seq: int, u, *, flags: int = CMD_ENABLE,
                   echo_time_us: int = 0) -> bytes:
    buf = bytearray(COMMAND_SIZE)
    encode_command_into(buf, session, seq, flags, echo_time_us, u)
    return bytes(buf)


_SIZES = {HELLO: (HELLO_SIZE,), HELLO_ACK: (HELLO_ACK_SIZE,),
          SENSOR: (SENSOR_SIZE, SENSOR_EVAL_SIZE), COMMAND: (COMMAND_SIZE,), BYE: (BYE_SIZE,)}


def _all_finite(values: tuple[float, ...]) -> bool:
    return all(math.isfinite(v) for v in values)


def decode(data: bytes | bytearray | memoryview, nbytes: int | None = None
           ) -> tuple[Frame | None, str]:
    """Decode one datagram (its first ``nbytes`` bytes); ``(frame, "")`` or ``(None, why)``.

    Never raises: anything that is not a well-formed frame of this protocol version is
    reported as malformed with the reason (for the counters and the log).
    """
    try:
        view = memoryview(data)
        if view.ndim != 1 or view.itemsize != 1:
            view = view.cast("B")
    except (TypeError, ValueError):
        return None, "not a byte buffer"
    n = len(view) if nbytes is None else nbytes
    if n < 0 or n > len(view):
        return None, "length out of the buffer"
    if n < HEADER_SIZE + 4:
        return None, "truncated"
    if n > MAX_DATAGRAM:
        return None, "oversized"
    magic, version, ftype, length, session, seq = _HEADER.unpack_from(view, 0)
    if magic != MAGIC:
        return None, "bad magic"
    if version != PROTOCOL_VERSION:
        return None, f"protocol version {version}"
    if ftype not in _SIZES:
        return None, f"unknown frame type {ftype}"
    if length != n:
        return None, "length field does not match the datagram"
    if length not in _SIZES[ftype]:
        return None, f"wrong length for {FRAME_TYPES[ftype]}"
    (crc,) = _CRC.unpack_from(view, n - 4)
    if zlib.crc32(view[:n - 4]) != crc:
        return None, "CRC mismatch"
    body = HEADER_SIZE
    if ftype == SENSOR:
        fields = _SENSOR.unpack_from(view, body)
        readings = fields[8:]
        status = fields[1]
        has_eval = n == SENSOR_EVAL_SIZE
        if bool(status & ST_EVALUATION) != has_eval:
            return None, "evaluation bit does not match the length"
        evaluation = _EVAL.unpack_from(view, body + _SENSOR.size) if has_eval else None
        if not _all_finite(readings) or (evaluation is not None and not _all_finite(evaluation)):
            return None, "non-finite reading"
        return SensorFrame(session, seq, fields[0], status, fields[2], fields[3], fields[4],
                           fields[5], fields[6], fields[7], readings, evaluation), ""
    if ftype == COMMAND:
        flags, _reserved, echo, *u = _COMMAND.unpack_from(view, body)
        if not all(math.isfinite(v) and -1.0 <= v <= 1.0 for v in u):
            return None, "valve input not finite or outside [-1, 1]"
        return CommandFrame(session, seq, flags, echo, tuple(u)), ""
    if ftype == HELLO:
        version_c, flags, _reserved = _HELLO.unpack_from(view, body)
        return Hello(session, flags, version_c), ""
    if ftype == HELLO_ACK:
        (version_b, caps, period_ns, n_s, n_v, layout, n_eval, watchdog_us, rig,
         box_time) = _HELLO_ACK.unpack_from(view, body)
        if period_ns == 0 or n_s != N_SENSORS or n_v != N_VALVES or n_eval not in (0, N_EVAL):
            return None, "unsupported channel layout"
        rig_id = rig.rstrip(b"\0").decode("utf-8", errors="replace")
        return HelloAck(session, version_b, caps, period_ns, n_s, n_v, layout, n_eval,
                        watchdog_us, rig_id, box_time), ""
    return Bye(session), ""


def parse_url(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` -> (host, port); ValueError with the reason otherwise."""
    prefix = "udp://"
    if not url.startswith(prefix):
        raise ValueError(f"{url!r} is not udp://HOST:PORT")
    rest = url[len(prefix):]
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host or not port_text.isdigit():
        raise ValueError(f"{url!r} is not udp://HOST:PORT")
    port = int(port_text)
    if not 1 <= port <= 65535:
        raise ValueError(f"port {port} outside 1..65535")
    return host.strip("[]"), port
