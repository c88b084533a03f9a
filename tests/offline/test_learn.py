"""The file loop: plan, recordings, learn. The update computed from files equals the
in-process update of ``run`` bit for bit; bad recordings are refused with one line and
leave the plan directory as it was; --reject rolls back; foreign layouts read with --map.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from tumourmimic.cli import main
from tumourmimic.control.parameters import load_controller_params
from tumourmimic.control.valve_map import parse_valve_map
from tumourmimic.experiment.closed_loop import identify_on_twin
from tumourmimic.experiment.runner import RunSettings, run_experiment
from tumourmimic.io.recordings import SUFFIX, SignalTable, read_columns, write_table
from tumourmimic.motion import load_trace
from tumourmimic.offline.learn import LearnError, learn_step, parse_map
from tumourmimic.offline.plan import build_plan, load_plan, write_plan
from tumourmimic.rig import load_rig
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch

START_S, DURATION_S, TRIALS = 1.0, 7.0, 3


def _trace(path: Path) -> Path:
    """A short synthetic 3D trace (12 s at 25 Hz, mm), irregular enough to be a trace."""
    t = np.arange(0.0, 12.0, 0.04)
    lr = 0.5 * np.sin(2 * np.pi * t / 3.7)
    ap = 1.5 * np.sin(2 * np.pi * t / 4.1 + 0.4)
    cc = 5.0 * np.sin(2 * np.pi * t / 3.9) ** 2 * (1 + 0.1 * np.sin(t))
    np.savetxt(path, np.column_stack([t, lr, ap, cc]), delimiter=",", header="t,LR,AP,CC",
               comments="")
    return path


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """One in-process run with ILC (recorded) and a plan of the same motion."""
    d = tmp_path_factory.mktemp("offline")
    motion = load_trace(_trace(d / "trace.csv"))
    nominal = load_rig()
    params = load_controller_params()
    true_rig = apply_mismatch(nominal, ParameterMismatch(), 0)
    # the map as a plan keeps it (TOML), so that plan and run use the same numbers
    vm = parse_valve_map(identify_on_twin(true_rig, nominal, seed=0).valve_map.to_toml())
    run = run_experiment(motion, nominal, RunSettings(
        ilc="heuristic", trials=TRIALS, seed=0, valve_map=vm, start_s=START_S,
        duration_s=DURATION_S, record=True, controller_params=params))
    plan = build_plan(motion, nominal, params, vm, start_s=START_S, duration_s=DURATION_S)
    return {"dir": d, "run": run, "plan": plan, "nominal": nominal, "valve_map": vm}


def _recording(plan, series, trial: int) -> SignalTable:
    """What a target logs of trial ``trial`` of the in-process run (t from its start)."""
    n = plan.n_samples
    t = np.arange(n) * plan.dt_s
    sig = {"t": t, "x_d": series["x_d"], "x_meas": series["x_meas"], "r_true": series["r_true"]}
    units = {"t": "s", "x_d": "m", "x_meas": "m", "r_true": "m"}
    return SignalTable(sig, units, {}, {"plan_hash": plan.hash, "trial": trial},
                       group=f"trial_{trial:03d}")


def _snapshot(d: Path) -> dict[str, str]:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(d.rglob("*")) if p.is_file()}


def _new_plan_dir(world, name: str, fmt: str = "mat") -> Path:
    out = world["dir"] / name
    write_plan(out, world["plan"], fmt)
    return out


def _desired_positions(path: Path) -> np.ndarray:
    cols = read_columns(path)
    return np.column_stack([cols.data[f"x_d{i}"] for i in (1, 2, 3)])


def test_the_update_from_files_equals_the_in_process_update_bit_for_bit(world):
    run = world["run"]
    d = _new_plan_dir(world, "bitwise")
    plan = load_plan(d)
    assert np.array_equal(plan.x_ref[0], run.trials[0].series["x_ref"])
    # desired_001 is the reference
    assert np.array_equal(_desired_positions(d / "desired_001.mat"), plan.x_ref[0])
    formats = ["mat", "csv", "dspace"]
    for j in range(1, TRIALS + 1):
        series = run.trials[j - 1].series
        fmt = formats[(j - 1) % len(formats)]
        rec = write_table(world["dir"] / f"bit_rec_{j}{SUFFIX[fmt]}",
                          _recording(plan, series, j), fmt)
        res = learn_step(plan, rec, algorithm="heuristic")
        x_d_file = _desired_positions(Path(res.summary["next_desired"]))
        if j < TRIALS:
            # the in-process run applied exactly this x_d in its next trial
            assert np.array_equal(x_d_file, run.trials[j].series["x_d"]), j
        else:
            expected = plan.x_ref + run.learner.flag_for_trial(TRIALS)
            cols = read_columns(Path(res.summary["next_desired"]))
            for m, name in enumerate(("x_d", "v_d", "a_d", "j_d")):
                got = np.column_stack([cols.data[f"{name}{i}"] for i in (1, 2, 3)])
                assert np.array_equal(got, expected[m]), name
        # the true error from the recording is the run's, on the same samples
        m = run.trials[j - 1].metrics
        assert res.summary["true"]["rms_mm"] == pytest.approx(m.rms_mm, rel=1e-5)
        assert res.summary["true"]["max_mm"] == pytest.approx(m.max_mm, rel=1e-5)
    assert [e["trial"] for e in res.summary["learning_curve"]] == [1, 2, 3]
    assert (d / "learn_003.png").stat().st_size > 10_000


def _refused(cli_runner, d: Path, rec: Path, *extra: str) -> str:
    before = _snapshot(d)
    result = cli_runner.invoke(main, ["learn", str(d), str(rec), *extra])
    assert result.exit_code == 2, (result.output, result.exception)
    err = result.stderr.strip()
    assert len(err.splitlines()) == 1 and err.startswith("tumourmimic: error: ")
    assert "Traceback" not in result.output
    assert _snapshot(d) == before  # a refused call changes nothing in PLAN_DIR
    return err


def test_bad_recordings_are_refused_with_one_line_and_change_nothing(world, cli_runner):
    run = world["run"]
    d = _new_plan_dir(world, "refusals")
    plan = load_plan(d)
    good = _recording(plan, run.trials[0].series, 1)
    path = world["dir"] / "bad.mat"

    def refuse(table: SignalTable, *words: str, extra: tuple[str, ...] = ()) -> None:
        write_table(path, table, "mat")
        err = _refused(cli_runner, d, path, *extra)
        assert str(path) in err
        for w in words:
            assert w in err, err

    t2 = SignalTable({**good.signals, "t": good.signals["t"] * 2.0}, good.units, {}, good.meta)
    refuse(t2, "'t'", "sample rate 500 Hz", "1000 Hz")
    half = {k: v[: plan.n_samples // 2] for k, v in good.signals.items()}
    refuse(SignalTable(half, good.units, {}, good.meta), "'t'", "too short")
    nan = good.signals["x_meas"].copy()
    nan[100, 1] = np.nan
    refuse(SignalTable({**good.signals, "x_meas": nan}, good.units, {}, good.meta),
           "'x_meas2'", "NaN")
    refuse(SignalTable(good.signals, good.units, {}, {**good.meta, "plan_hash": "0" * 64}),
           "'plan_hash'", "belongs to plan 000000000000")
    missing = {k: v for k, v in good.signals.items() if k != "x_meas"}
    refuse(SignalTable(missing, good.units, {}, good.meta), "'x_meas1'", "missing")
    gap = {k: np.delete(v, 500, axis=0) for k, v in good.signals.items()}
    refuse(SignalTable(gap, good.units, {}, good.meta), "'t'", "gap")
    refuse(SignalTable(good.signals, {**good.units, "x_meas": "furlong"}, {}, good.meta),
           "'x_meas1'", "unit 'furlong'")
    refuse(SignalTable(good.signals, good.units, {}, {**good.meta, "trial": 2}),
           "'trial'", "trial 2", "desired_001.mat")
    # a recording of another desired trajectory (x_d off by 5 um)
    off = good.signals["x_d"] + 5e-6
    refuse(SignalTable({**good.signals, "x_d": off}, good.units, {}, good.meta),
           "'x_d1'", "does not follow", "desired_001.mat")
    # and --reject with nothing learned yet
    before = _snapshot(d)
    result = cli_runner.invoke(main, ["learn", str(d), "--reject"])
    assert result.exit_code == 2 and "nothing to reject" in result.stderr
    assert _snapshot(d) == before


def test_reject_rolls_back_to_the_previous_desired_trajectory(world, cli_runner):
    run = world["run"]
    d = _new_plan_dir(world, "reject")
    plan = load_plan(d)
    recs = [write_table(world["dir"] / f"rj_{j}.mat", _recording(plan, run.trials[j - 1].series,
                                                                 j), "mat")
            for j in (1, 2)]
    learn_step(plan, recs[0], algorithm=None, plot=False)
    res2 = learn_step(plan, recs[1], algorithm=None, plot=False)
    first = _desired_positions(d / "desired_003.mat")
    result = cli_runner.invoke(main, ["learn", str(d), "--reject", "--json"])
    assert result.exit_code == 0, result.output
    assert not (d / "desired_003.mat").exists()
    assert (d / "desired_002.mat").exists()
    assert (d / "rejected" / "trial_002_1" / "desired_003.mat").exists()
    # learning from trial 2 again gives the same desired_003: the learner forgot it
    again = learn_step(plan, recs[1], algorithm=None, plot=False)
    assert np.array_equal(_desired_positions(d / "desired_003.mat"), first)
    assert again.summary["rms_mm"] == res2.summary["rms_mm"]
    with pytest.raises(LearnError, match="learns with heuristic ILC"):
        learn_step(plan, recs[1], algorithm="norm-optimal")


def test_foreign_layouts_read_with_map_give_the_same_update(world, cli_runner):
    run = world["run"]
    plan_obj = world["plan"]
    series = run.trials[0].series
    n = plan_obj.n_samples
    # reference result: tumourmimic's own recording
    d_ref = _new_plan_dir(world, "map_ref")
    own = write_table(world["dir"] / "own.h5", _recording(plan_obj, series, 1), "h5")
    learn_step(load_plan(d_ref), own, algorithm=None, plot=False)
    expected = _desired_positions(d_ref / "desired_002.mat")

    # a CSV in another column order, other names, mm, time in ms, no plan hash
    csv_path = world["dir"] / "scope.csv"
    cols = {"Pos3": series["x_meas"][:, 2] * 1e3, "Time [ms]": np.arange(n) * 1.0,
            "Des1 [m]": series["x_d"][:, 0], "Pos1": series["x_meas"][:, 0] * 1e3,
            "Des3 [m]": series["x_d"][:, 2], "Pos2": series["x_meas"][:, 1] * 1e3,
            "Des2 [m]": series["x_d"][:, 1]}
    lines = [";".join(cols)] + [";".join(repr(float(v[k])) for v in cols.values())
                                for k in range(n)]
    csv_path.write_text("Name;Scope01\n" + "\n".join(lines) + "\n", encoding="utf-8")
    d_csv = _new_plan_dir(world, "map_csv")
    mapping = ("t=Time,x_d1=Des1,x_d2=Des2,x_d3=Des3,"
               "x_meas1=Pos1:mm,x_meas2=Pos2:mm,x_meas3=Pos3:mm")
    result = cli_runner.invoke(main, ["learn", str(d_csv), str(csv_path), "--map", mapping,
                                      "--no-plot", "--json"])
    assert result.exit_code == 0, (result.output, result.stderr)
    got = _desired_positions(d_csv / "desired_002.mat")
    # mm -> m by a factor 1e-3 is not exact in binary: the update agrees to rounding
    assert np.allclose(got, expected, rtol=0, atol=1e-12)
    # without the map the missing variable is named
    err = _refused(cli_runner, d_csv, csv_path)
    assert "'t' is missing" in err and "--map t=VAR" in err

    # a ControlDesk-style v7.3 export built by hand, signals under block paths
    cd_path = world["dir"] / "capture.mat"
    with h5py.File(cd_path, "w", userblock_size=512) as f:
        refs = f.create_group("#refs#")
        top = f.create_group("trial1")
        top.attrs["MATLAB_class"] = np.bytes_("struct")
        x = top.create_group("X")
        x.create_dataset("Data", data=(np.arange(n) * 1e-3)[None, :])
        x.create_dataset("Unit", data=np.array([ord("s")], dtype=np.uint16)[:, None]
                         ).attrs["MATLAB_class"] = np.bytes_("char")
        names, datas, units = [], [], []
        for k, (nm, arr) in enumerate([(f"ctrl/xd{i + 1}", series["x_d"][:, i]) for i in
                                       range(3)] + [(f"sens/pos{i + 1}", series["x_meas"][:, i])
                                                    for i in range(3)]):
            for lst, key, val in ((names, f"n{k}", nm), (units, f"u{k}", "m")):
                ds = refs.create_dataset(key, data=np.array([ord(c) for c in val],
                                                            dtype=np.uint16)[:, None])
                ds.attrs["MATLAB_class"] = np.bytes_("char")
                lst.append(ds.ref)
            datas.append(refs.create_dataset(f"d{k}", data=arr[None, :]).ref)
        y = top.create_group("Y")
        for fld, lst in (("Name", names), ("Data", datas), ("Unit", units)):
            y.create_dataset(fld, data=np.array(lst, dtype=h5py.ref_dtype)[:, None],
                             dtype=h5py.ref_dtype)
    d_cd = _new_plan_dir(world, "map_cd")
    learn_step(load_plan(d_cd), cd_path, algorithm=None, plot=False, mapping=parse_map(
        "x_d1=xd1,x_d2=xd2,x_d3=xd3,x_meas1=pos1,x_meas2=pos2,x_meas3=sens/pos3"))
    assert np.array_equal(_desired_positions(d_cd / "desired_002.mat"), expected)


def test_twin_play_then_learn_through_the_cli(world, cli_runner, tmp_path):
    d = world["dir"] / "cli_plan"
    write_plan(d, world["plan"], "h5")
    rec = tmp_path / "rec_001.mat"
    result = cli_runner.invoke(main, ["twin", "play", str(d), str(d / "desired_001.h5"),
                                      "--out", str(rec), "--format", "dspace", "--valves",
                                      str(d / "state" / "valve_map.toml"), "--json"])
    assert result.exit_code == 0, (result.output, result.stderr)
    with h5py.File(rec, "r") as f:  # MAT v7.3 opens in h5py
        assert "Y" in f["rec_001"]
    result = cli_runner.invoke(main, ["learn", str(d), str(rec), "--json"])
    assert result.exit_code == 0, (result.output, result.stderr)
    s = json.loads(result.stdout)
    assert set(s["rms_mm"]) == {"cylinder_1", "cylinder_2", "cylinder_3", "end_effector"}
    assert 0.0 < s["true"]["rms_mm"] < 0.2 and s["true"]["max_mm"] >= s["true"]["rms_mm"]
    assert s["next_desired"].endswith("desired_002.h5") and s["trial"] == 1
    assert isinstance(s["guard"], list)
    # the second play runs desired_002 and learn takes it as trial 2
    rec2 = tmp_path / "rec_002.csv"
    result = cli_runner.invoke(main, ["twin", "play", str(d), s["next_desired"], "--out",
                                      str(rec2), "--format", "csv", "--valves",
                                      str(d / "state" / "valve_map.toml")])
    assert result.exit_code == 0, (result.output, result.stderr)
    result = cli_runner.invoke(main, ["learn", str(d), str(rec2), "--json"])
    assert result.exit_code == 0, (result.output, result.stderr)
    assert json.loads(result.stdout)["trial"] == 2
    # playing an old desired file is refused by learn: it is not the current one
    rec_old = tmp_path / "old.h5"
    cli_runner.invoke(main, ["twin", "play", str(d), str(d / "desired_002.h5"), "--out",
                             str(rec_old), "--valves", str(d / "state" / "valve_map.toml")])
    err = _refused(cli_runner, d, rec_old)
    assert "trial 2" in err and "desired_003.h5" in err


def test_twin_play_stopped_by_the_supervisor_exits_3_and_writes_nothing(
        world, cli_runner, tmp_path, monkeypatch):
    # The trip itself is the supervisor's (tests/experiment/test_faults.py); here the
    # command's answer to it: exit 3 as `run`, one line, the report under --json.
    from tumourmimic.experiment import play

    report = {"name": "tracking-error", "code": 8, "t_s": 1.25, "channel": "cylinder 3",
              "detail": "cylinder 3 tracking error +2.60 mm beyond 2.5 mm for 50 samples"}

    def tripped(*args, **kwargs):
        raise play.PlayFault("the safety supervisor tripped: ...; nothing recorded",
                             report=report, source="twin play")

    monkeypatch.setattr(play, "play_trial", tripped)
    d = world["dir"] / "tripped_plan"
    write_plan(d, world["plan"], "h5")
    rec = tmp_path / "rec.h5"
    args = ["twin", "play", str(d), str(d / "desired_001.h5"), "--out", str(rec)]
    result = cli_runner.invoke(main, args)
    assert result.exit_code == 3, (result.output, result.stderr)
    assert result.stderr.startswith("tumourmimic: twin play: the safety supervisor tripped")
    assert len(result.stderr.strip().splitlines()) == 1 and not rec.exists()
    result = cli_runner.invoke(main, [*args, "--json"])
    assert result.exit_code == 3
    out = json.loads(result.stdout)
    assert out["fault"] == report and out["recording"] is None and out["trial"] == 1


def test_plan_refuses_a_non_empty_directory_before_any_work(world, cli_runner, tmp_path):
    # plan through the CLI: a non-empty directory is refused before any work
    out = tmp_path / "p"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    result = cli_runner.invoke(main, ["plan", "--motion", str(world["dir"] / "trace.csv"),
                                      "--start", "1", "--duration", "7", "--out", str(out),
                                      "--valves", str(tmp_path / "none.toml")])
    assert result.exit_code == 2 and "not empty" in result.stderr
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_the_lung_trace_plans_plays_and_learns(shared_data, cli_runner, tmp_path, world):
    """A real patient trace (8 s from 100 s): plan, one play, one learn step."""
    trace = shared_data / "lung_trace3_large_SI.txt"
    d = tmp_path / "lung"
    vm = tmp_path / "valves.toml"
    world["valve_map"].save(vm)
    result = cli_runner.invoke(main, ["plan", "--motion", str(trace), "--start", "100",
                                      "--duration", "8", "--valves", str(vm), "--out", str(d),
                                      "--format", "csv", "--json"])
    assert result.exit_code == 0, (result.output, result.stderr)
    rec = tmp_path / "rec.csv"
    result = cli_runner.invoke(main, ["twin", "play", str(d), str(d / "desired_001.csv"),
                                      "--out", str(rec), "--valves", str(vm)])
    assert result.exit_code == 0, (result.output, result.stderr)
    result = cli_runner.invoke(main, ["learn", str(d), str(rec), "--json"])
    assert result.exit_code == 0, (result.output, result.stderr)
    assert (d / "desired_002.csv").exists() and (d / "learn_001.png").exists()
    shutil.rmtree(d)


def test_a_periodic_motion_plans_plays_and_learns(world, cli_runner, tmp_path):
    """One period per trial: lead-in and lead-out as in run, the learner in periodic mode."""
    vm = tmp_path / "valves.toml"
    world["valve_map"].save(vm)
    d = tmp_path / "periodic"
    result = cli_runner.invoke(main, ["plan", "--motion", "sin", "--period", "1.5",
                                      "--valves", str(vm), "--out", str(d), "--json"])
    assert result.exit_code == 0, (result.output, result.stderr)
    info = json.loads(result.stdout)
    assert info["periodic"] and info["n_samples"] == 1500
    desired = d / "desired_001.mat"
    for j in (1, 2):
        rec = tmp_path / f"p{j}.h5"
        result = cli_runner.invoke(main, ["twin", "play", str(d), str(desired), "--out",
                                          str(rec), "--valves", str(vm)])
        assert result.exit_code == 0, (result.output, result.stderr)
        result = cli_runner.invoke(main, ["learn", str(d), str(rec), "--json", "--no-plot"])
        assert result.exit_code == 0, (result.output, result.stderr)
        s = json.loads(result.stdout)
        assert s["trial"] == j and 0.0 < s["true"]["rms_mm"] < 0.2
        desired = Path(s["next_desired"])
    assert desired.name == "desired_003.mat"
