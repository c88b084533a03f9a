"""``console --io``: console runs against ``tumourmimic twin serve`` over UDP.

Through the worker API the pages use (:class:`LiveRun`): the box is started by the test on
127.0.0.1 port 0 (lock-step, so the numbers do not depend on the machine's load) and
stopped by it; every process (box, the run's worker) is checked to have ended.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from consolerun import RUN_TIMEOUT_S, finish, wait_for

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "realtime"))
from boxproc import serve

from tumourmimic.console.worker import LiveRun, RunRequest

pytest.importorskip("nicegui")

#: sin, 2 s period: lead-in 2 s, trials of 2 s, lead-out 2 s (short runs over the link)
MOTION = {"source": "sin", "motion_opts": {"period": "2"}}


@pytest.fixture(scope="module")
def valves(tmp_path_factory) -> str:
    from tumourmimic.control.identification import nominal_valve_map
    from tumourmimic.rig import load_rig

    path = tmp_path_factory.mktemp("valves") / "valves.toml"
    nominal_valve_map(load_rig()).save(path)
    return str(path)


def _trial_groups(h5: Path) -> dict[str, dict]:
    with h5py.File(h5, "r") as f:
        return {k: {"attrs": dict(f[k].attrs), **{d: f[k][d][()] for d in f[k]}}
                for k in f if k.startswith("trial_")}


def test_a_console_run_on_a_lockstep_box_pauses_and_e_stops_the_box(tmp_path, valves):
    out = tmp_path / "run"
    with serve("--lockstep", "--seed", "0") as (url, box):
        live = LiveRun()
        live.start(RunRequest(**MOTION, trials=2, speed=None, out_dir=str(out), io_url=url,
                              valves_path=valves))
        live.command("pause")  # read at the first chunk: the run halts after trial 1
        s = wait_for(live, lambda s: s["status"] == "paused after trial 1", RUN_TIMEOUT_S,
                     "the pause after trial 1")
        assert s["plant"] == {"url": url, "mode": "lock-step", "rig_id": s["plant"]["rig_id"],
                              "scored_on": "true"}
        assert [t["trial"] for t in s["trials"]] == [1]
        # a lock-step box only moves on a command: while paused, nothing comes
        n = s["chunks"]
        time.sleep(1.0)
        assert live.state.snapshot()["chunks"] == n
        live.command("resume")
        wait_for(live, lambda s: s["piece"] == "trial" and s["trial"] == 2, 120, "trial 2")
        live.command("estop")
        s = finish(live)
        assert box.poll() is None  # the box serves on after the run (BYE, not a crash)
    assert box.returncode is not None
    assert mp.active_children() == []

    assert s["error"] == "" and s["status"] == "finished", s
    assert "E-STOP" in s["banner"] and "trial 2" in s["banner"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["realtime"]["mode"] == "lock-step" and summary["realtime"]["io"] == url
    assert "evaluation channel" in summary["error_basis"]
    stop = summary["stopped"]
    assert stop["action"] == "estop" and stop["trials_done"] == 1 and stop["trial"] == 2
    groups = _trial_groups(out / "results.h5")
    done = [g for g in groups.values() if "rms_mm" in g["attrs"]]
    assert len(done) == 1 and len(done[0]["t"]) == 2000  # trial 1, complete
    assert done[0]["attrs"]["rms_mm"] == pytest.approx(s["trials"][0]["rms_mm"], rel=1e-9)
    # trial 2, cut by the e-stop: from the stop on the host sent closed valves (ENABLE off),
    # and the box's true state (its evaluation channel) shows the pistons coming to rest
    cut = [g for g in groups.values() if g["attrs"].get("piece") == "trial"]
    assert len(cut) == 1
    g = cut[0]
    k = int(np.searchsorted(g["t"], stop["t_s"] - 1e-9))
    assert 0 < k < len(g["t"]) and np.all(g["u"][k:] == 0.0) and np.any(g["u"][:k] != 0.0)
    assert np.max(np.abs(g["v_true"][:k])) > 5e-3  # moving before the e-stop, m/s
    assert np.max(np.abs(g["v_true"][-50:])) < 0.2 * np.max(np.abs(g["v_true"][:k]))
    qa = (out / "report.html").read_text()
    assert "ended by the operator: estop" in qa
    assert f"I/O box {url} (lock-step" in qa  # the plant the record names is the box


def test_a_box_without_the_true_state_is_scored_on_the_sensors_and_a_lost_box_is_a_fault(
        tmp_path, valves):
    out = tmp_path / "run"
    with serve("--lockstep", "--seed", "0", "--no-evaluation") as (url, box):
        live = LiveRun()
        live.start(RunRequest(**MOTION, trials=3, speed=None, out_dir=str(out), io_url=url,
                              valves_path=valves))
        s = wait_for(live, lambda s: len(s["trials"]) >= 1, RUN_TIMEOUT_S, "trial 1")
        assert s["plant"]["scored_on"] == "sensors"
        # the live "true" line is the measured one: the box sends no true state
        h = s["history"]
        assert np.array_equal(h["r_true"], h["r_meas"])
        box.kill()
        s = finish(live)
    assert mp.active_children() == []
    assert s["error"] == "" and s["status"] == "finished", s
    assert "FAULT DETECTED" in s["banner"] and "box-lost" in s["banner"], s["banner"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fault"]["detected"]["name"] == "box-lost"
    assert "SENSOR readings" in summary["error_basis"]
    assert summary["realtime"]["evaluation_channel"] is False
    done = [g for g in _trial_groups(out / "results.h5").values() if "rms_mm" in g["attrs"]]
    assert 1 <= len(done) <= 2 and all(len(g["t"]) == 2000 for g in done)
    # scored on the sensors: the recorded "true" end effector is the measured one
    assert all(np.array_equal(g["r_true"], g["r_meas"]) for g in done)
    assert "SENSOR readings" in (out / "report.html").read_text()
