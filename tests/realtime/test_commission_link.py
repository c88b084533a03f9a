"""``commission --io``: the commissioning sequence through ``tumourmimic twin serve``.

Every box binds 127.0.0.1 port 0 and is stopped by :func:`boxproc.serve` whatever happens;
every CLI call is a subprocess with a timeout. The box runs in lock-step (deterministic),
so the records over the link can be compared with the twin's offline records bit for bit.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys

import numpy as np
import pytest
from boxproc import child_env, serve

from tumourmimic.commission.experiments import CommissionSettings, run_commissioning
from tumourmimic.commission.link import commission_over_link, open_link
from tumourmimic.commission.records import read_commission
from tumourmimic.commission.twin_plant import CommissionTwinPlant
from tumourmimic.errors import TumourMimicError
from tumourmimic.rig import load_rig
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch
from tumourmimic.twin.plant import Twin

TIMEOUT_S = 300
#: a short part of the sequence: the supply check and one blocked-piston charge/discharge
SHORT = CommissionSettings(experiments=("supply", "blocked"), hold_positions_m=(0.025,))


def _commission(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tumourmimic", "commission", *args],
                          capture_output=True, text=True, env=child_env(), timeout=TIMEOUT_S)


def test_records_over_the_link_equal_the_twins_offline_records(tmp_path):
    """Lock-step over loopback, ``twin serve --seed 5`` gives exactly the records the
    twin of seed 5 gives offline (no sensor offsets: the served twin has none); the
    folder has no truth.toml."""
    nominal = load_rig()
    with serve("--lockstep", "--seed", "5") as (url, _proc):
        link = open_link(url, SHORT)
        report = commission_over_link(tmp_path, link, nominal, settings=SHORT)
    assert report["status"] == "complete" and report["mode"] == "lock-step"
    assert report["records"] == ["supply", "blocked_0"]
    assert not (tmp_path / "truth.toml").exists()
    linked = read_commission(tmp_path).records

    true_rig = apply_mismatch(nominal, ParameterMismatch(), 5)
    offline = run_commissioning(CommissionTwinPlant(Twin(true_rig, seed=5), np.zeros(3)),
                                nominal, SHORT)
    assert [r.name for r in linked] == [r.name for r in offline]
    for a, b in zip(linked, offline, strict=True):
        assert a.u.shape == b.u.shape and np.array_equal(a.u, b.u), a.name
        assert np.array_equal(a.sensors, b.sensors), a.name
    # the pistons were held during the charge: every position reading stays put
    blocked = linked[1].sensors
    assert np.ptp(blocked[:, 2]) < 1e-4
    # and the chambers were charged towards the supply and vented again
    assert blocked[:, 3:].max() > 3.0e5 and blocked[-1, 3:].max() < 1.6e5


def test_supervisor_stops_commissioning_over_the_link_and_keeps_the_records(tmp_path):
    """A pressure sensor that drops out on the box (0 bar at 0.3 s, during the supply
    check) trips the commissioning supervisor: exit 3, one message, the folder keeps
    the supply record taken up to the trip, the report says stopped."""
    out = tmp_path / "comm"
    with serve("--lockstep", "--seed", "2", "--fault", "pressure-dropout:2A@0.3") as (url, _):
        res = _commission("--io", url, "--experiments", "supply", "--out", str(out))
    assert res.returncode == 3, res.stderr
    assert "pressure reading 0.000 bar of chamber 2A" in res.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "stopped" and report["records"] == ["supply"]
    assert "chamber 2A" in report["message"] and not (out / "truth.toml").exists()
    rec = read_commission(out).records[0]
    # what was measured up to the trip: the dropped-out reading is its last sample
    assert rec.sensors[-1, 3 + 2] == 0.0 and rec.sensors.shape[0] < 601


def test_io_refuses_twin_options_and_a_missing_box(tmp_path):
    out = tmp_path / "comm"
    res = _commission("--io", "udp://127.0.0.1:9", "--seed", "3", "--out", str(out))
    assert res.returncode == 2 and "--seed" in res.stderr and "twin serve" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and not out.exists()
    # a port nobody listens on: one line after the connect timeout, nothing written
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    res = _commission("--io", f"udp://127.0.0.1:{port}", "--out", str(out))
    assert res.returncode == 2 and "no answer from" in res.stderr, res.stderr
    assert not out.exists()


def test_open_link_refuses_a_box_at_another_rate():
    with serve("--lockstep", "--rate", "500") as (url, _proc), pytest.raises(
            TumourMimicError, match="samples at 500 Hz, the commissioning at 1000 Hz"):
        open_link(url, SHORT)
