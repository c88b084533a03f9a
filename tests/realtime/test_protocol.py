"""The I/O protocol: frames round-trip, and the decoders never raise on garbage."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tumourmimic.realtime import protocol as pr

READINGS = np.array([0.01, -0.02, 0.05, 2e5, 3e5, 4e5, 5e5, 6e5, 7e5])
EVAL = np.arange(pr.N_EVAL, dtype=float) * 0.5


def _valid_frames() -> list[bytes]:
    return [
        pr.encode_hello(7, pr.HELLO_RESTART),
        pr.encode_hello_ack(7, capabilities=pr.CAP_LOCKSTEP | pr.CAP_EVALUATION,
                            period_ns=1_000_000, watchdog_us=5000, rig_id="rig#1",
                            box_time_us=123, n_eval=pr.N_EVAL),
        pr.encode_sensor(7, 42, READINGS, EVAL, box_time_us=99, status=pr.ST_SAFE,
                         cmd_seq=41, rtt_us=80),
        pr.encode_sensor(7, 43, READINGS),
        pr.encode_command(7, 42, [0.1, -0.2, 0.3, -0.4, 0.5, -1.0], echo_time_us=99),
        pr.encode_bye(7),
    ]


def test_frames_round_trip_with_their_fields():
    hello, ack, sensor, sensor_plain, cmd, bye = (pr.decode(f)[0] for f in _valid_frames())
    assert hello == pr.Hello(7, pr.HELLO_RESTART)
    assert ack.rate_hz == 1000.0 and ack.rig_id == "rig#1" and ack.watchdog_us == 5000
    assert ack.capabilities & pr.CAP_LOCKSTEP and ack.n_eval == pr.N_EVAL
    assert sensor.seq == 42 and sensor.cmd_seq == 41 and sensor.rtt_us == 80
    assert sensor.status & pr.ST_SAFE and sensor.status & pr.ST_EVALUATION
    assert np.array_equal(sensor.readings, READINGS)  # float64: bit for bit
    assert np.array_equal(sensor.evaluation, EVAL)
    assert sensor_plain.evaluation is None and not sensor_plain.status & pr.ST_EVALUATION
    assert cmd.u == (0.1, -0.2, 0.3, -0.4, 0.5, -1.0) and cmd.flags == pr.CMD_ENABLE
    assert bye == pr.Bye(7)


def test_documented_sizes_and_offsets():
    # docs/io-protocol.md gives these numbers to firmware writers
    assert pr.HEADER_SIZE == 16
    assert (pr.HELLO_SIZE, pr.HELLO_ACK_SIZE, pr.BYE_SIZE) == (28, 76, 20)
    assert (pr.SENSOR_SIZE, pr.SENSOR_EVAL_SIZE, pr.COMMAND_SIZE) == (132, 300, 84)
    frame = pr.encode_sensor(9, 5, READINGS, box_time_us=77, status=0, cmd_seq=4)
    assert frame[:4] == b"TMIO" and frame[4] == 1 and frame[5] == pr.SENSOR
    assert struct.unpack_from("<HII", frame, 6) == (132, 9, 5)
    assert struct.unpack_from("<Q", frame, 16)[0] == 77
    assert struct.unpack_from("<I", frame, 28)[0] == 4
    assert struct.unpack_from("<9d", frame, 56) == tuple(READINGS)
    assert struct.unpack_from("<I", frame, 128)[0] == zlib.crc32(frame[:128])
    cmd = pr.encode_command(9, 5, [0.5] * 6)
    assert struct.unpack_from("<6d", cmd, 32) == (0.5,) * 6


@pytest.mark.parametrize("index", range(6))
def test_every_flipped_bit_and_every_truncation_is_refused(index):
    frame = _valid_frames()[index]
    for cut in range(len(frame)):
        assert pr.decode(frame[:cut])[0] is None
    for byte in range(len(frame)):
        for bit in (0, 3, 7):
            bad = bytearray(frame)
            bad[byte] ^= 1 << bit
            assert pr.decode(bad)[0] is None


def test_values_the_box_must_not_act_on_are_malformed():
    assert pr.decode(pr.encode_command(1, 0, [1.5, 0, 0, 0, 0, 0]))[1].startswith("valve input")
    assert pr.decode(pr.encode_command(1, 0, [float("nan")] + [0] * 5))[0] is None
    bad = READINGS.copy()
    bad[3] = float("inf")
    assert pr.decode(pr.encode_sensor(1, 0, bad))[1] == "non-finite reading"
    assert pr.decode(b"\0" * (pr.MAX_DATAGRAM + 1))[1] == "oversized"


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=3000))
def test_random_bytes_never_raise(data):
    frame, why = pr.decode(data)
    assert (frame is None) == bool(why)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(range(6)), st.integers(0, 400), st.binary(max_size=2500),
       st.integers(0, 2 ** 32 - 1))
def test_truncated_oversized_and_mutated_frames_never_raise(index, cut, tail, mutation):
    frame = _valid_frames()[index]
    for data in (frame[:cut], frame + tail, frame[:cut] + tail):
        out, why = pr.decode(data)
        assert (out is None) == bool(why)
    bad = bytearray(frame)
    bad[mutation % len(bad)] = (mutation >> 8) & 0xFF
    out, why = pr.decode(bad)
    if out is not None:  # only when the "mutation" wrote the byte that was there
        assert bytes(bad) == frame


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2 ** 32 - 1), st.integers(0, 2 ** 32 - 1),
       st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
       st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=9, max_size=9))
def test_well_formed_frames_decode_to_what_was_sent(session, seq, u, readings):
    cmd = pr.decode(pr.encode_command(session, seq, u))[0]
    assert (cmd.session, cmd.seq, cmd.u) == (session, seq, tuple(u))
    sensor = pr.decode(pr.encode_sensor(session, seq, readings))[0]
    assert sensor.readings == tuple(readings)


def test_decode_accepts_a_receive_buffer_and_a_byte_count():
    buf = bytearray(pr.MAX_DATAGRAM + 1)
    frame = _valid_frames()[4]
    buf[:len(frame)] = frame
    assert isinstance(pr.decode(buf, len(frame))[0], pr.CommandFrame)
    assert pr.decode(buf, len(frame) + 1)[0] is None
    assert pr.decode(buf, -1)[0] is None and pr.decode(buf, 10 ** 6)[0] is None
    assert pr.decode("text")[0] is None  # type: ignore[arg-type]


@pytest.mark.parametrize("url,ok", [("udp://127.0.0.1:5000", ("127.0.0.1", 5000)),
                                    ("udp://[::1]:7", ("::1", 7)),
                                    ("tcp://x:1", None), ("udp://host", None),
                                    ("udp://h:0", None), ("udp://h:99999", None)])
def test_parse_url(url, ok):
    if ok is None:
        with pytest.raises(ValueError):
            pr.parse_url(url)
    else:
        assert pr.parse_url(url) == ok
