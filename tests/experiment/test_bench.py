"""`tumourmimic bench`: it runs, reports every key with a sane value, and the loops agree.

A benchmark, not a timed test: no speed threshold is checked here.
"""

from __future__ import annotations

import json
import math
import os

import pytest

from tumourmimic.cli import main
from tumourmimic.experiment.bench import TARGETS, BenchSettings, format_table, target_met

#: The figures every bench report carries.
REPORT_KEYS = ("realtime_factor", "scipy_speedup", "controller_step_us", "cold_start_s",
               "warm_start_s", "position_difference_um")


@pytest.mark.slow
def test_bench_quick_json(cli_runner):
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    result = cli_runner.invoke(main, ["bench", "--quick", "--json", "--repeats", "1"])
    assert result.exit_code == 0, (result.output, result.stderr)
    report = json.loads(result.stdout)
    for key in REPORT_KEYS:
        assert key in report, key
    # the quick benchmark skips the cold start (a full compilation)
    assert report["cold_start_s"] is None and report["quick"] is True
    for key in ("realtime_factor", "scipy_speedup", "controller_step_us", "warm_start_s",
                "loop_realtime_factor", "scipy_wall_s_per_sim_s", "compiled_wall_s_per_sim_s",
                "controller_step_raw_us", "cli_import_s", "identification_s"):
        value = report[key]
        assert isinstance(value, float) and math.isfinite(value) and value > 0.0, (key, value)
    # scipy's RK45 and the compiled RK4 give the same closed loop: well below a micrometre
    # with ideal-resolution sensors (same noise sequence) ...
    diff = report["position_difference_um"]
    assert math.isfinite(diff) and 0.0 <= diff < 1.0, diff
    # ... and within a few encoder counts (about 5 um each) with the shipped quantisation
    assert 0.0 <= report["position_difference_quantised_um"] < 50.0
    for key in ("position_difference_horizon_um", "compiled_step_halving_um"):
        assert math.isfinite(report[key]) and report[key] >= 0.0, key
    assert report["accuracy_window_s"] == pytest.approx(0.25)
    assert report["scipy_rhs_evaluations_per_ms"] > 6.0
    assert set(report["targets_met"]) == set(TARGETS)
    if affinity is not None:
        assert os.sched_getaffinity(0) == affinity  # the pinning was undone


def test_bench_table_and_targets():
    report = {key: 1.0 for key in REPORT_KEYS}
    report.update(cold_start_s=None, repeats=3, trials=10, scipy_horizon_s=3.0,
                  scipy_method="RK45", start_trials=10, pinned_cpu=0,
                  machine={"cpu": "x", "cpu_count": 2, "python": "3", "numba": "0",
                           "numpy": "2", "scipy": "1"})
    text = format_table(report)
    assert "skipped" in text and "MISSED" in text and "met" in text
    assert target_met("realtime_factor", 151.0) and not target_met("realtime_factor", 149.0)
    assert target_met("controller_step_us", 19.0) and not target_met("warm_start_s", 5.1)
    assert target_met("cold_start_s", None) is None


def test_bench_settings_refuse_nonsense():
    with pytest.raises(ValueError):
        BenchSettings(repeats=0)
    with pytest.raises(ValueError):
        BenchSettings(scipy_horizon_s=0.0)
    quick = BenchSettings.quick(2)
    assert quick.repeats == 2 and not quick.cold_start
