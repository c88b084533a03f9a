"""`tumourmimic run` end to end: the JSON summary, the results directory, refusals."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from tumourmimic.cli import main


def _run(cli_runner, args):
    return cli_runner.invoke(main, ["run", *args])


def test_run_json_and_results_directory(cli_runner, tmp_path):
    out = tmp_path / "res"
    result = _run(cli_runner, ["--ilc", "off", "--trials", "2", "--json", "--out", str(out)])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["controller"] == "cascaded" and summary["ilc"] == "off"
    assert [t["trial"] for t in summary["trials"]] == [1, 2]
    for t in summary["trials"]:
        assert set(t) == {"trial", "rms_mm", "max_mm", "rms_axis_mm", "max_axis_mm"}
        assert set(t["rms_axis_mm"]) == {"LR", "AP", "CC"}
        assert 0.0 < t["rms_mm"] <= t["max_mm"] < 5.0
    assert summary["simulated_s"] == pytest.approx(4.0 * 4)  # lead-in, 2 trials, lead-out
    assert summary["settle_time_s"] == 4.0
    for name in ("results.h5", "metrics.csv", "summary.json", "tracking.png", "error.png",
                 "pneumatics.png", "convergence.png"):
        assert (out / name).is_file(), name
    with h5py.File(out / "results.h5") as f:
        g = f["trial_002"]
        assert g["r_true"].shape == (4000, 3) and g["u"].shape == (4000, 6)
        assert g["p_meas"].attrs["unit"] == "Pa"
        # the stored metrics are those of the true state against the reference
        err = np.linalg.norm(g["r_true"][:] - g["r_ref"][:], axis=1) * 1e3
        assert g.attrs["rms_mm"] == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-9)
        assert g.attrs["rms_mm"] == pytest.approx(summary["trials"][1]["rms_mm"], rel=1e-5)
    assert list(tmp_path.glob("res/.*tmp*")) == []


@pytest.mark.parametrize(
    ("args", "where"),
    [
        (["--trials", "0"], "--trials"),
        (["--trials", "two"], "--trials"),
        (["--bandwidth", "-3"], "--bandwidth"),
        (["--motion", "no_such_file.txt"], "no_such_file.txt"),
        (["--amplitude", "2,4,60"], "cannot perform"),
        (["--ilc", "off", "--save-learned", "x.npz"], "--save-learned"),
        (["--save-learned", "x.txt"], "--save-learned"),
        (["--rig", "missing_rig.toml"], "missing_rig.toml"),
        (["--motion", "sin", "--irregular"], "--irregular"),
    ],
)
def test_bad_input_is_one_line_and_status_2(cli_runner, args, where, tmp_path):
    out = tmp_path / "o"
    result = _run(cli_runner, [*args, "--json", "--out", str(out)])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and where in lines[0] and "Traceback" not in result.stderr
    assert not (out / "results.h5").exists()


def test_norm_optimal_model_events_are_not_guard_actions(cli_runner):
    """The lifted-model identification is learning bookkeeping; the guard did not act."""
    result = _run(cli_runner, ["--ilc", "norm-optimal", "--trials", "3", "--json"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    actions = {ev["action"] for ev in summary["ilc_events"]}
    assert "model" in actions                       # the model was identified and reported
    assert all(ev["action"] in ("rollback", "frozen", "bound")
               for ev in summary["guard_acted"])
