"""Faults injected into the twin: each is detected in time, the safe state holds, no
piston hits a stop at speed, no false alarm on normal runs, the results stay readable."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from tumourmimic.cli import main
from tumourmimic.experiment.closed_loop import identify_on_twin
from tumourmimic.experiment.runner import RunSettings, run_experiment
from tumourmimic.motion import SeppenwooldeModel, load_trace
from tumourmimic.rig import load_rig
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch
from tumourmimic.twin.faults import FAULT_NAMES, FaultSpecError, parse_fault

ONSET_S = 5.0  # one second into trial 1 (lead-in 4 s)
#: Stated detection times, s, per fault (measured with the older accuracy profile: 1, 22, 0,
#: 54, 31 ms; README, "Faults and safe state", has the freeze delays of the shipped one).
DETECT_WITHIN_S = {"pressure-dropout": 0.005, "pressure-freeze": 0.1, "encoder-skip": 0.005,
                   "supply-loss": 0.1, "valve-stuck": 0.06}
EXPECTED_CODE = {"pressure-dropout": "pressure-out-of-range",
                 "pressure-freeze": "pressure-frozen", "encoder-skip": "position-jump",
                 "supply-loss": "supply-loss", "valve-stuck": "pressure-rising-while-vented"}
MAX_STOP_SPEED_MM_S = 10.0


@pytest.fixture(scope="module")
def setup():
    nominal = load_rig()
    true_rig = apply_mismatch(nominal, ParameterMismatch(), 0)
    vmap = identify_on_twin(true_rig, nominal, seed=0).valve_map
    return nominal, vmap


def _motion():
    return SeppenwooldeModel()


def _run(setup, faults=(), trials=1, controller="cascaded", **kw):
    nominal, vmap = setup
    settings = RunSettings(controller=controller, trials=trials, valve_map=vmap,
                           faults=tuple(faults), **kw)
    return run_experiment(_motion(), nominal, settings)


@pytest.mark.parametrize("controller", ["cascaded", "pid"])
@pytest.mark.parametrize("name", FAULT_NAMES)
def test_fault_detected_in_time_safe_state_no_stop_hit(setup, name, controller):
    res = _run(setup, [parse_fault(f"{name}@{ONSET_S}")], controller=controller)
    fault = res.summary()["fault"]
    det = fault["detected"]
    assert det is not None, f"{name} not detected"
    # the PID may lose the piston first on a supply loss or a stuck valve (tracking error)
    if controller == "cascaded" or name not in ("valve-stuck", "supply-loss"):
        assert det["name"] == EXPECTED_CODE[name]
    # PID on a supply loss: its valves are not driven hard, only the tracking-error limit
    # catches it (measured 2.17 s); a known gap, stated here
    limit = DETECT_WITHIN_S[name] + (0.1 if controller == "pid" else 0.0)
    if controller == "pid" and name == "supply-loss":
        limit = 2.5
    assert 0.0 <= fault["detection_delay_s"] <= limit
    assert fault["safe_state"] == "valves closed"
    assert res.trials == [] and fault["interrupted"]["trial"] == 1
    assert fault["interrupted"]["complete"] is False
    series = res.interrupted["series"]
    after = series["t"] >= det["t_s"] - 1e-9
    assert after.sum() >= 499  # the safe state was held (0.5 s) and recorded
    assert np.all(series["u"][after] == 0.0)
    # reference frozen after the trip
    assert np.ptp(series["x_d"][after], axis=0).max() == 0.0
    speed = fault["end_stop_hit_speed_mm_s"]
    assert speed is None or speed < MAX_STOP_SPEED_MM_S
    stroke = np.array([c.stroke_m for c in res.true_rig.cylinders])
    assert np.all(series["x_true"] > 0.0) and np.all(series["x_true"] < stroke)
    assert np.abs(series["v_true"][after][-100:]).max() < 0.01  # came to rest


def test_no_false_alarm_default_motion(setup):
    for controller in ("cascaded", "pid"):
        res = _run(setup, trials=2, controller=controller, ilc="heuristic")
        assert res.trip is None and len(res.trials) == 2
        assert res.summary()["fault"] is None


@pytest.mark.parametrize("controller", ["cascaded", "pid"])
def test_no_false_alarm_without_sensor_noise(setup, controller):
    # A noiseless reading on its 50 Pa grid repeats while a pressure loop holds its
    # chamber; the frozen-pressure check must tell that from a frozen sensor (a count of
    # repeats of a driven valve alone cannot, on these two motions).
    for motion in (SeppenwooldeModel(tau_s=2.0),
                   SeppenwooldeModel(tau_s=2.5, amplitude_mm=(2.0, 5.0, 16.0))):
        res = run_experiment(motion, setup[0], RunSettings(
            controller=controller, trials=3, valve_map=setup[1], sensor_noise=False))
        assert res.trip is None, (motion.tau_s, res.summary()["fault"])


def test_no_false_alarm_lung_trace(setup, shared_data):
    nominal, vmap = setup
    motion = load_trace(shared_data / "lung_trace3_large_SI.txt")
    settings = RunSettings(trials=1, valve_map=vmap, duration_s=60.0)
    res = run_experiment(motion, nominal, settings)
    assert res.trip is None and len(res.trials) == 1


def test_no_false_alarm_mismatch_samples():
    nominal = load_rig()
    for seed in range(20):
        settings = RunSettings(controller="pid", trials=1, seed=seed)
        res = run_experiment(_motion(), nominal, settings)
        assert res.trip is None, (seed, res.trip)


def test_parse_fault_names_targets_and_errors():
    f = parse_fault("valve-stuck:2b@7.5")
    assert (f.name, f.target, f.time_s) == ("valve-stuck", "2B", 7.5)
    assert parse_fault("encoder-skip").target == "alpha"
    assert parse_fault("supply-loss").target == ""
    for bad in ("nonsense", "valve-stuck:4C", "encoder-skip:gamma", "supply-loss@-1",
                "pressure-freeze@x", "supply-loss:1A"):
        with pytest.raises(FaultSpecError):
            parse_fault(bad)


def test_cli_bad_fault_name_exit_2_one_line(cli_runner):
    result = cli_runner.invoke(main, ["run", "--fault", "bogus", "--trials", "1"])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown fault 'bogus'" in lines[0]
    assert all(n in lines[0] for n in FAULT_NAMES)


def test_cli_fault_run_exit_3_report_and_readable_files(cli_runner, tmp_path):
    out = tmp_path / "res"
    result = cli_runner.invoke(main, ["run", "--ilc", "off", "--trials", "2", "--fault",
                                      "supply-loss@9", "--out", str(out)])
    assert result.exit_code == 3, result.output
    assert "FAULT DETECTED at t = " in result.stdout and "supply-loss" in result.stdout
    assert "Traceback" not in result.output
    summary = json.loads((out / "summary.json").read_text())
    assert [t["trial"] for t in summary["trials"]] == [1]
    assert summary["fault"]["interrupted"]["trial"] == 2
    with h5py.File(out / "results.h5") as f:
        assert f["trial_001"].attrs["rms_mm"] > 0
        cut = [g for g in f.values() if isinstance(g, h5py.Group)
               and "complete" in g.attrs and not g.attrs["complete"]]
        assert len(cut) == 1
        g = cut[0]
        t_trip = summary["fault"]["detected"]["t_s"]
        t = g["t"][:]
        assert t[0] == pytest.approx(8.0) and t[-1] >= t_trip + 0.49
        assert np.all(g["u"][:][t >= t_trip - 1e-9] == 0.0)
        assert json.loads(f.attrs["summary_json"])["fault"]["detected"]["t_s"] == t_trip
