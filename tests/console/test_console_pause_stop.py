"""Pause after the current trial, resume, stop: a console run on the twin.

Through the worker API the pages use (:class:`LiveRun`). On the twin a pause freezes the
simulation at the trial boundary and a stop finishes the trial under way and runs the
lead-out, so the finished trials of a paused and stopped run equal those of an
uninterrupted run of that many trials, sample for sample.
"""

from __future__ import annotations

import csv
import json
import multiprocessing as mp
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from consolerun import RUN_TIMEOUT_S, finish, wait_for

from tumourmimic.console.worker import LiveRun, RunRequest

pytest.importorskip("nicegui")

#: sin, 2 s period: lead-in 2 s, trials of 2 s, lead-out 2 s
MOTION = {"source": "sin", "motion_opts": {"period": "2"}}


def _groups(h5: Path) -> dict[str, dict]:
    with h5py.File(h5, "r") as f:
        return {k: {"attrs": dict(f[k].attrs), **{d: f[k][d][()] for d in f[k]}}
                for k in f if k.startswith("trial_")}


def test_pause_after_the_trial_resume_and_stop_keep_the_finished_trials_complete(tmp_path):
    out = tmp_path / "paused"
    live = LiveRun()
    # 2x real time: a trial takes 1 s of wall time, long enough to stop inside trial 2
    live.start(RunRequest(**MOTION, trials=4, speed=2.0, out_dir=str(out)))
    live.command("pause")  # during the lead-in: the run halts after trial 1
    s = wait_for(live, lambda s: s["status"] == "paused after trial 1", RUN_TIMEOUT_S,
                 "the pause after trial 1")
    assert s["paused"] and s["running"] and [t["trial"] for t in s["trials"]] == [1]
    t_paused = s["history"]["t"][-1]
    assert t_paused == pytest.approx(4.0, abs=0.05)  # lead-in 2 s + trial 1 of 2 s
    n = s["chunks"]
    time.sleep(1.0)  # two trials' worth of simulated time at this speed: nothing moves
    s = live.state.snapshot()
    assert s["chunks"] == n and s["paused"]
    live.command("resume")
    wait_for(live, lambda s: s["piece"] == "trial" and s["trial"] == 2, 60, "trial 2")
    live.command("stop")  # trial 2 is finished, then the lead-out, then the run ends
    s = finish(live)
    assert mp.active_children() == []
    assert s["error"] == "" and s["status"] == "finished"
    assert s["banner"].startswith("stopped by the operator") and "in trial 2" in s["banner"]
    assert "2 of 4 trials completed" in s["banner"]

    summary = json.loads((out / "summary.json").read_text())
    stop = summary["stopped"]
    # asked for in trial 2 (1 trial done then); trial 2 was finished, then the lead-out
    assert (stop["action"], stop["trial"], stop["trials_requested"]) == ("stop", 2, 4)
    assert stop["trials_done"] == 1 and 4.0 < stop["t_s"] < 6.0
    assert [t["trial"] for t in summary["trials"]] == [1, 2]
    with open(out / "metrics.csv", newline="") as f:
        assert [int(r["trial"]) for r in csv.DictReader(f)] == [1, 2]
    groups = _groups(out / "results.h5")
    trials = sorted((g for g in groups.values() if "rms_mm" in g["attrs"]),
                    key=lambda g: g["t"][0])
    assert [len(g["t"]) for g in trials] == [2000, 2000]
    assert {g["attrs"].get("piece") for g in groups.values()} >= {"lead_in", "lead_out"}
    qa = (out / "report.html").read_text()
    assert "ended by the operator: stop at t = " in qa and "in trial 2; 2 of 4 trials" in qa

    # the same run, uninterrupted, with 2 trials and no pacing: the same samples
    ref_out = tmp_path / "reference"
    ref = LiveRun()
    ref.start(RunRequest(**MOTION, trials=2, speed=None, out_dir=str(ref_out)))
    r = finish(ref)
    assert r["error"] == "" and r["banner"] == ""
    assert mp.active_children() == []
    ref_trials = sorted((g for g in _groups(ref_out / "results.h5").values()
                         if "rms_mm" in g["attrs"]), key=lambda g: g["t"][0])
    for a, b in zip(trials, ref_trials, strict=True):
        for key in ("t", "r_true", "r_meas", "u", "p_true"):
            assert np.array_equal(a[key], b[key]), key
    assert [t["rms_mm"] for t in summary["trials"]] == \
        [t["rms_mm"] for t in json.loads((ref_out / "summary.json").read_text())["trials"]]
    assert "ended by the operator" not in (ref_out / "report.html").read_text()
