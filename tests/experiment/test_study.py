"""Monte Carlo study: reproducible per sample whatever runs it, honest statistics, CLI."""

from __future__ import annotations

import concurrent.futures as cf
import csv
import importlib.util
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tumourmimic.cli import main
from tumourmimic.errors import InfeasibleMotionError, TumourMimicError
from tumourmimic.experiment.study import (
    PERCENTILES,
    STUDY_MISMATCH,
    SampleResult,
    StudyResult,
    StudySettings,
    describe_percentiles,
    mismatch_factors,
    run_study,
    sample_seed,
    write_study_outputs,
)
from tumourmimic.motion import make_model
from tumourmimic.rig import load_rig
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch

# Short runs: a 2 s breathing period and one trial per sample (two in the CLI test).
FAST = StudySettings(samples=3, trials=1, seed=11, worst=2)
FAST_MOTION = {"tau_s": 2.0}


@pytest.fixture(scope="module")
def nominal():
    return load_rig()


@pytest.fixture(scope="module")
def motion():
    return make_model("seppenwoolde", **FAST_MOTION)


@pytest.fixture(scope="module")
def in_process(motion, nominal) -> StudyResult:
    calls: list[tuple[int, int]] = []
    result = run_study(motion, nominal, FAST, workers=1,
                       progress=lambda s, done, total: calls.append((done, total)))
    result.extra["progress_calls"] = calls
    return result


def _numbers(result: StudyResult) -> list[str]:
    """Everything the seed determines, per sample, as comparable text."""
    return [json.dumps(s.as_dict(timing=False), sort_keys=True) for s in result.samples]


def test_sample_seeds_depend_on_study_seed_and_index_only():
    seeds = [sample_seed(7, k) for k in range(50)]
    assert len(set(seeds)) == 50
    assert seeds == [sample_seed(7, k) for k in range(50)]
    assert seeds[:5] != [sample_seed(8, k) for k in range(5)]
    children = np.random.SeedSequence(7).spawn(3)
    assert [int(c.generate_state(1, np.uint32)[0]) for c in children] == seeds[:3]


def test_factors_are_one_without_mismatch_and_inside_the_ranges_with_it(nominal):
    same = mismatch_factors(nominal, apply_mismatch(nominal, ParameterMismatch.none(), 3))
    assert all(v == pytest.approx(1.0) for v in same.values())
    assert len(same) == 30
    for seed in range(20):
        f = mismatch_factors(nominal, apply_mismatch(nominal, STUDY_MISMATCH, seed))
        for name, value in f.items():
            group = ("conductance" if name.startswith("conductance") else
                     "dead_volume" if name.startswith("dead_volume") else
                     "supply_pressure" if name == "supply_gauge" else
                     "sensor_noise" if name == "sensor_noise" else
                     "mass" if "mass" in name else "friction")
            hi = getattr(STUDY_MISMATCH, group)[1]
            assert 1.0 - hi - 1e-12 <= value <= 1.0 + hi + 1e-12, name


def test_same_seed_same_numbers_with_one_or_two_workers(in_process, motion, nominal):
    two = run_study(motion, nominal, FAST, workers=2)
    assert two.local_workers == 2 and "process pool" in two.executor
    assert _numbers(two) == _numbers(in_process)
    assert two.percentiles() == in_process.percentiles()
    assert [s.index for s in two.samples] == [0, 1, 2]
    # both processes ran samples, each with its own numba load
    assert len({s.worker.rsplit(":", 1)[0] for s in two.samples}) == 2


def test_percentiles_and_worst_cases_follow_the_samples(in_process):
    pct = in_process.percentiles()
    for metric in ("final_rms_mm", "final_max_mm"):
        values = np.array([getattr(s, metric) for s in in_process.samples])
        p = pct[metric]
        assert [p[f"p{q}"] for q in PERCENTILES] == pytest.approx(
            np.percentile(values, PERCENTILES), rel=1e-12)
        assert p["mean"] == pytest.approx(values.mean())
        assert p["max"] == values.max()
        assert p["p5"] <= p["p25"] <= p["p50"] <= p["p75"] <= p["p95"] <= p["max"]
    worst = in_process.worst()
    assert len(worst) == 2
    rms = sorted((s.final_rms_mm for s in in_process.samples), reverse=True)
    assert [w.final_rms_mm for w in worst] == rms[:2]
    for s in in_process.samples:
        assert s.final_rms_mm == s.trial_rms_mm[-1]
        assert s.best_rms_mm == min(s.trial_rms_mm) == s.trial_rms_mm[s.best_trial - 1]
        assert 0 < s.final_rms_mm <= s.final_max_mm
    summary = in_process.summary()
    assert summary["percentiles"] == pct
    assert [w["index"] for w in summary["worst"]] == [w.index for w in worst]
    assert in_process.extra["progress_calls"] == [(1, 3), (2, 3), (3, 3)]


def test_describe_percentiles_leaves_diverged_samples_out():
    d = describe_percentiles([1.0, 2.0, math.nan, 3.0, math.inf])
    assert d["p50"] == 2.0 and d["max"] == 3.0 and d["mean"] == 2.0
    assert all(math.isnan(v) for v in describe_percentiles([math.nan]).values())


def _fake(index: int, rms: float) -> SampleResult:
    return SampleResult(index, 100 + index, rms, 2 * rms, (rms, rms, rms), (rms,), 1, rms, (),
                        {"mass_1": 1.0 + index / 10}, 1.0, 0.0, "host:1:1")


def test_a_diverged_sample_is_worst_first_and_outside_the_percentiles(tmp_path: Path):
    samples = [_fake(0, 0.1), _fake(1, math.nan), _fake(2, 0.3)]
    result = StudyResult(StudySettings(samples=3, worst=2), "m", "rig", samples, 2.0, "x", 1)
    summary = result.summary()
    assert summary["non_finite_samples"] == [1]
    assert [w["index"] for w in summary["worst"]] == [1, 2]
    assert summary["percentiles"]["final_rms_mm"]["max"] == 0.3
    written = write_study_outputs(result, tmp_path / "out")
    full = json.loads(written[0].read_text())  # strict JSON: NaN written as null
    assert full["sample_results"][1]["final_rms_mm"] is None
    assert written[2].stat().st_size > 0


class CountingExecutor(cf.ThreadPoolExecutor):
    """A thread pool that counts what is submitted to it."""

    def __init__(self) -> None:
        super().__init__(max_workers=2)
        self.submitted = 0

    def submit(self, fn, /, *args, **kwargs):  # type: ignore[override]
        self.submitted += 1
        return super().submit(fn, *args, **kwargs)


def test_a_passed_in_executor_runs_the_samples_and_stays_open(in_process, motion, nominal):
    shorter = replace(FAST, samples=2)
    with CountingExecutor() as executor:
        result = run_study(motion, nominal, shorter, executor=executor)
        assert executor.submitted == 2
        assert executor.submit(sum, [1, 2]).result() == 3  # not shut down by the study
    assert "CountingExecutor" in result.executor and result.local_workers is None
    # and a shorter study has the same first samples as a longer one
    assert _numbers(result) == _numbers(in_process)[:2]


def test_infeasible_motion_is_refused_before_any_sample_runs(nominal):
    too_far = make_model("seppenwoolde", tau_s=2.0, amplitude_mm=(2, 4, 60))
    with CountingExecutor() as executor, pytest.raises(InfeasibleMotionError):
        run_study(too_far, nominal, FAST, executor=executor)
    assert executor.submitted == 0


@pytest.mark.parametrize("field,value", [
    ("samples", 0), ("trials", 0), ("controller", "lqr"), ("ilc", "on"), ("seed", -1),
    ("worst", -2),
])
def test_bad_settings_name_the_parameter(field, value):
    # the library names its parameter; the CLI names the option (test_cli_* below)
    with pytest.raises(TumourMimicError) as err:
        StudySettings(**{field: value})
    assert err.value.source == field


def test_cli_json_and_out_files(cli_runner, tmp_path: Path):
    out = tmp_path / "study"
    res = cli_runner.invoke(main, ["study", "--samples", "2", "--trials", "2", "--period", "2",
                                   "--workers", "1", "--seed", "4", "--worst", "1",
                                   "--json", "--out", str(out)])
    assert res.exit_code == 0, res.output + res.stderr
    assert res.stdout.count("\n") == 1  # one JSON object, no progress bar on stdout
    d = json.loads(res.stdout)
    for key in ("percentiles", "worst", "samples", "trials", "seed", "wall_s",
                "samples_per_s", "error_basis", "parameter_mismatch", "worker_load"):
        assert key in d
    assert set(d["percentiles"]) == {"final_rms_mm", "final_max_mm"}
    assert set(d["percentiles"]["final_rms_mm"]) == {"p5", "p25", "p50", "p75", "p95",
                                                     "mean", "max"}
    assert len(d["worst"]) == 1 and "factors" in d["worst"][0] and d["samples"] == 2
    w = d["worst"][0]
    assert len(w["trial_rms_mm"]) == 2 and w["final_rms_mm"] == w["trial_rms_mm"][-1]
    assert w["best_rms_mm"] == min(w["trial_rms_mm"]) == w["trial_rms_mm"][w["best_trial"] - 1]
    assert "study" not in res.stderr  # the progress bar is off in --json mode
    assert sorted(p.name for p in out.iterdir()) == ["histogram.png", "samples.csv",
                                                     "study.json"]
    rows = list(csv.DictReader((out / "samples.csv").open()))
    assert [int(r["seed"]) for r in rows] == [sample_seed(4, 0), sample_seed(4, 1)]
    assert float(rows[0]["final_rms_mm"]) > 0 and "conductance_3B" in rows[0]
    full = json.loads((out / "study.json").read_text())
    assert len(full["sample_results"]) == 2 and full["percentiles"] == d["percentiles"]
    assert (out / "histogram.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_text_output_and_progress_bar_label(cli_runner):
    res = cli_runner.invoke(main, ["study", "--samples", "1", "--trials", "1", "--period", "2",
                                   "--workers", "1"])
    assert res.exit_code == 0, res.output + res.stderr
    assert res.stderr.startswith("study")  # click draws the bar itself only on a terminal
    assert "final RMS 3D" in res.stdout and "samples/s" in res.stdout


@pytest.mark.parametrize("args,option", [
    (["--samples", "0"], "--samples"),
    (["--samples", "many"], "--samples"),
    (["--trials", "-1"], "--trials"),
    (["--workers", "0"], "--workers"),
    (["--worst", "x"], "--worst"),
    (["--seed", "1.5"], "--seed"),
    (["--controller", "lqr"], "--controller"),
    (["--ilc", "yes"], "--ilc"),
    (["--duration", "-1"], "--duration"),
    (["--period", "abc"], "--period"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers"),
    (["--rig", "no-such-rig.toml"], "no-such-rig.toml"),
])
def test_cli_bad_options_give_one_line_and_exit_2(cli_runner, args, option):
    res = cli_runner.invoke(main, ["study", *args, "--json"])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tumourmimic: error: ")
    assert option in lines[0]
    assert res.stdout == ""


@pytest.mark.skipif(importlib.util.find_spec("distributed") is not None,
                    reason="dask.distributed is installed")
def test_cli_scheduler_without_dask_says_how_to_install_it(cli_runner):
    res = cli_runner.invoke(main, ["study", "--scheduler", "tcp://127.0.0.1:8786", "--json"])
    assert res.exit_code == 2
    line = res.stderr.strip()
    assert "\n" not in line and "--scheduler" in line and "tumourmimic[study]" in line
