"""``tumourmimic twin serve`` in its own process: watchdog, lost box, loss, latency, CLI.

Every box binds 127.0.0.1 port 0 and is stopped by :func:`boxproc.serve` whatever happens;
every run is a subprocess with a timeout.
"""

from __future__ import annotations

import json
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from boxproc import child_env, serve

from tumourmimic.realtime import protocol as pr

RUN_TIMEOUT_S = 900


def _valves(tmp_path: Path) -> str:
    from tumourmimic.control.identification import nominal_valve_map
    from tumourmimic.rig import load_rig

    path = tmp_path / "valves.toml"
    nominal_valve_map(load_rig()).save(path)
    return str(path)


def _run(*args: str, timeout: float = RUN_TIMEOUT_S) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tumourmimic", "run", *args],
                          capture_output=True, text=True, env=child_env(), timeout=timeout)


class RawClient:
    """A bare protocol client: handshake, answer frames, stop."""

    def __init__(self, url: str):
        host, port = pr.parse_url(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect((host, port))
        self.session = 0x5EED

    def recv(self, timeout: float) -> pr.Frame | None:
        if not select.select([self.sock], [], [], timeout)[0]:
            return None
        return pr.decode(self.sock.recv(4096))[0]

    def hello(self) -> pr.HelloAck:
        self.sock.send(pr.encode_hello(self.session))
        end = time.monotonic() + 10
        while time.monotonic() < end:
            frame = self.recv(1.0)
            if isinstance(frame, pr.HelloAck):
                return frame
        raise AssertionError("no HELLO_ACK")

    def close(self):
        self.sock.close()


def test_a_client_that_stops_sending_gets_its_valves_closed_within_5_ms():
    with serve("--seed", "0") as (url, proc):
        client = RawClient(url)
        try:
            ack = client.hello()
            assert ack.watchdog_us == 5000 and not ack.capabilities & pr.CAP_LOCKSTEP
            u = [0.4, 0.0, 0.0, 0.0, 0.0, 0.0]
            frame = None
            while not isinstance(frame, pr.SensorFrame):
                frame = client.recv(5.0)
            assert not frame.status & pr.ST_SAFE  # not armed before the first command
            # one command (valve 1A open), then silence
            client.sock.send(pr.encode_command(client.session, frame.seq, u))
            # now silent: the box must close every valve on its own
            safe = None
            end = time.monotonic() + 5
            while safe is None and time.monotonic() < end:
                frame = client.recv(0.5)
                if isinstance(frame, pr.SensorFrame) and frame.status & pr.ST_SAFE:
                    safe = frame
            assert safe is not None and safe.status & pr.ST_WATCHDOG
            applied = safe.evaluation[pr.EVAL_U:pr.EVAL_U + 6]
            assert np.all(np.array(applied) == 0.0)
            # the box decides an interval's inputs at its end (its tick), the watchdog is
            # checked before every tick: the first interval with closed valves starts one
            # sample before this frame, at most 5 ms after the last command (box clock)
            assert safe.last_cmd_us > 0
            closed_from_us = safe.box_time_us - 1000
            assert 0 < closed_from_us - safe.last_cmd_us <= 5000
            # commands are ignored until a new HELLO
            client.sock.send(pr.encode_command(client.session, safe.seq, u))
            later = [f for f in (client.recv(0.2) for _ in range(5))
                     if isinstance(f, pr.SensorFrame)]
            assert later and all(f.status & pr.ST_SAFE for f in later)
            assert client.hello().session == client.session
            frame = None
            while not isinstance(frame, pr.SensorFrame):
                frame = client.recv(1.0)
            assert not frame.status & pr.ST_SAFE
        finally:
            client.close()
    assert proc.returncode == 128 + signal.SIGTERM


def test_garbage_datagrams_are_counted_and_never_stop_the_box():
    with serve("--lockstep") as (url, _proc):
        client = RawClient(url)
        try:
            for junk in (b"", b"TMIO", b"\xff" * 3000, pr.encode_command(1, 0, [0] * 6)[:-1]):
                client.sock.send(junk)
            client.hello()
            frame = client.recv(5.0)
            assert isinstance(frame, pr.SensorFrame) and frame.seq == 0
            client.sock.send(pr.encode_command(client.session, 0, [0] * 6))
            frame = client.recv(5.0)
            assert isinstance(frame, pr.SensorFrame) and frame.seq == 1
            assert frame.bad_frames == 4
        finally:
            client.close()


def test_loss_of_one_percent_of_the_frames_completes_and_is_counted(tmp_path):
    valves = _valves(tmp_path)
    with serve("--lockstep", "--seed", "0", "--loss", "0.01") as (url, _proc):
        res = _run("--io", url, "--trials", "1", "--ilc", "off", "--seed", "0", "--valves",
                   valves, "--json")
    assert res.returncode == 0, res.stderr
    rt = json.loads(res.stdout)["realtime"]
    # 12 000 cycles, 1 % of the sensor frames and 1 % of the commands dropped
    assert rt["cycles"] == 12000
    assert 120 <= rt["lost_frames"] <= 480


def test_5_ms_latency_trips_to_the_safe_state_and_says_why(tmp_path):
    valves = _valves(tmp_path)
    with serve("--seed", "0", "--latency-ms", "5") as (url, _proc):
        res = _run("--io", url, "--trials", "1", "--ilc", "off", "--seed", "0", "--valves",
                   valves, "--json")
    assert res.returncode == 3, res.stderr
    summary = json.loads(res.stdout)
    det = summary["fault"]["detected"]
    assert det["name"] == "late-cycles", det
    rtt_ms = float(det["detail"].split("last round trip ")[1].split(" ms")[0])
    assert rtt_ms >= 5.0
    assert summary["fault"]["safe_state"] == "valves closed"
    assert summary["realtime"]["late_frames"] >= 3


@pytest.mark.slow
def test_cli_lockstep_run_equals_the_offline_run(tmp_path):
    valves = _valves(tmp_path)
    args = ["--trials", "3", "--seed", "0", "--valves", valves, "--json"]
    with serve("--lockstep", "--seed", "0") as (url, _proc):
        remote = _run("--io", url, *args)
    offline = _run(*args)
    assert remote.returncode == 0 and offline.returncode == 0, remote.stderr + offline.stderr
    a, b = json.loads(remote.stdout), json.loads(offline.stdout)
    assert [(t["rms_mm"], t["max_mm"]) for t in a["trials"]] == \
        [(t["rms_mm"], t["max_mm"]) for t in b["trials"]]
    assert a["trials"] == b["trials"]
    assert a["realtime"]["cycles"] == 20000 and "evaluation channel" in a["error_basis"]


def test_serve_mismatch_scale_picks_the_same_true_rig_as_run(tmp_path):
    # the box's twin and the offline twin from the same --seed and --mismatch-scale
    valves = _valves(tmp_path)
    args = ["--trials", "1", "--period", "1", "--ilc", "off", "--seed", "5", "--valves",
            valves, "--json"]
    with serve("--lockstep", "--seed", "5", "--mismatch-scale", "2") as (url, _proc):
        remote = _run("--io", url, *args)
    offline = _run(*args, "--mismatch-scale", "2")
    unscaled = _run(*args)
    assert {remote.returncode, offline.returncode, unscaled.returncode} == {0}, (
        remote.stderr + offline.stderr + unscaled.stderr)
    a, b, c = (json.loads(r.stdout)["trials"] for r in (remote, offline, unscaled))
    assert a == b
    assert a != c


def test_run_io_refuses_what_the_link_cannot_do(tmp_path):
    # without --valves the valves are identified over the link: nothing answers there
    res = _run("--io", "udp://127.0.0.1:9", "--trials", "1", timeout=300)
    assert res.returncode == 2 and "no answer from udp://127.0.0.1:9" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr
    res = _run("--io", "tcp://x:1", "--trials", "1", timeout=300)
    assert res.returncode == 2 and "udp://HOST:PORT" in res.stderr
    res = _run("--io", "udp://127.0.0.1:9", "--controller", "pid", "--fault", "supply-loss",
               timeout=300)
    assert res.returncode == 2 and "twin serve" in res.stderr
