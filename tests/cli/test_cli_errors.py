"""Every user mistake is one line ``tumourmimic: error: <where>: <what>``, exit status 2.

Each test reproduces a defect found by trying the CLI as a new user would, through the
CLI in a subprocess (``python -m tumourmimic``), and checks the one line: what the user
typed is named ("where"), the allowed range or choice is stated ("what"), no traceback,
no progress line before it.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from importlib import resources
from pathlib import Path

import pytest

from tumourmimic.io import strict_json

SRC = Path(__file__).resolve().parents[2] / "src"


def cli(args: list[str], cwd: Path | None = None,
        timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": f"{SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    return subprocess.run([sys.executable, "-m", "tumourmimic", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd, env=env)


def one_error_line(out: subprocess.CompletedProcess, where: str, *what: str) -> str:
    assert out.returncode == 2, (out.returncode, out.stderr)
    assert "Traceback" not in out.stderr + out.stdout
    lines = out.stderr.splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith(f"tumourmimic: error: {where}: "), lines[0]
    for fragment in what:
        assert fragment.lower() in lines[0].lower(), lines[0]
    return lines[0]


def _shipped(name: str) -> str:
    return resources.files("tumourmimic").joinpath("data", name).read_text()


@pytest.mark.parametrize(("args", "where", "what"), [
    (["run", "--trials", "0"], "--trials", "must lie in [1, 1000], got 0"),
    (["run", "--trials", "1e9"], "--trials", "not a whole number"),
    (["run", "--duration", "-3"], "--duration", "must lie in (0, 3600] s, got -3"),
    (["run", "--duration", "nan"], "--duration", "not a finite number"),
    (["run", "--bandwidth", "5000"], "--bandwidth", "must lie in (0, 1000] Hz, got 5000"),
    (["run", "--bandwidth", "inf"], "--bandwidth", "not a finite number"),
    (["run", "--observer-bandwidth", "0"], "--observer-bandwidth", "must lie in (0, 10000] Hz"),
    (["run", "--pressure-time-constant", "-1"], "--pressure-time-constant",
     "must lie in (0, 1000] ms"),
    (["run", "--seed", "-1"], "--seed", "must lie in [0, 4294967295], got -1"),
    (["study", "--samples", "0"], "--samples", "must lie in [1, 100000]"),
    (["study", "--workers", "0"], "--workers", "must lie in [1, 256]"),
    (["motion", "--rate", "1e9"], "--rate", "must lie in (0, 10000] Hz"),
    (["motion", "--ramp", "-1"], "--ramp", "must lie in [0, 60] s"),
    (["twin", "--demo", "--input", "2"], "--input", "must lie in [-1, 1], got 2"),
    (["bench", "--repeats", "0"], "--repeats", "must lie in [1, 100]"),
])
def test_numeric_options_outside_their_physical_range_are_refused_with_it(args, where, what):
    one_error_line(cli(args), where, what)


@pytest.mark.parametrize(("args", "where", "what"), [
    (["run", "--bogus"], "--bogus", "no such option"),
    (["run", "--controller", "lqr"], "--controller", "'lqr' is not one of 'cascaded', 'pid'"),
    (["study", "--ilc", "on"], "--ilc", "'on' is not one of 'off', 'heuristic', 'norm-optimal'"),
    (["run", "--profile", "fast"], "--profile", "is not one of 'accuracy', 'valve-friendly'"),
    (["run", "--trials"], "--trials", "requires an argument"),
    (["identify"], "--out", "this option is required"),
    (["flyaway"], "tumourmimic", "no such command 'flyaway'"),
    (["twin"], "tumourmimic twin", "nothing to do: add --demo"),
])
def test_click_usage_errors_are_one_line_not_a_usage_block(args, where, what):
    line = one_error_line(cli(args), where, what)
    assert "Usage:" not in line


@pytest.mark.parametrize(("args", "where", "what"), [
    # the source the user typed, not click's metavar SOURCE
    (["motion", "triangle"], "triangle", "neither a model"),
    (["run", "--motion", "triangle"], "--motion", "neither a model"),
    # the library's tau_s is --period
    (["run", "--period", "0.1"], "--period", "must lie in [0.5, 60] s"),
    # a cross-check of the controller settings is about the option that changed it
    (["run", "--bandwidth", "200"], "--bandwidth", "below a quarter of the outer rate"),
    # a periodic motion has no start: the library's start_s is --start
    (["run", "--trials", "1", "--start", "5"], "--start", "whole periods"),
    (["run", "--amplitude", "1,2"], "--amplitude", "three comma-separated numbers"),
    (["run", "--fault", "valve-stuck:9Z"], "--fault", "1A"),
])
def test_where_names_the_option_the_user_typed(args, where, what):
    one_error_line(cli(args), where, what)


def test_a_progress_line_is_never_printed_before_the_error():
    # found inside the run (the schedule refuses --start for a periodic motion), after the
    # point where a progress bar could start. Without --json, so that a bar would be drawn.
    out = cli(["run", "--trials", "2", "--start", "5"])
    one_error_line(out, "--start")
    assert "running" not in out.stderr


@pytest.mark.parametrize("option", ["--rig", "--controller-config", "--valves", "--learned"])
def test_a_directory_given_as_a_file_says_so(tmp_path, option):
    out = cli(["run", option, str(tmp_path), "--trials", "1"])
    one_error_line(out, str(tmp_path), "is a directory")


def test_a_directory_given_as_an_output_file_says_so(tmp_path):
    target = tmp_path / "plot.png"
    target.mkdir()
    one_error_line(cli(["motion", "--plot", str(target)]), "--plot", "is a directory")


def test_controller_value_outside_its_range_is_refused_with_the_file_key_and_line(tmp_path):
    text = _shipped("controller.toml").replace("outer_damping = 1.13", "outer_damping = 50")
    path = tmp_path / "c.toml"
    path.write_text(text)
    line = text.splitlines().index(next(ln for ln in text.splitlines()
                                        if ln.startswith("outer_damping = 50"))) + 1
    one_error_line(cli(["run", "--controller-config", str(path), "--trials", "1"]),
                   f"{path}: cascaded.outer_damping, line {line}", "must lie in (0, 5], got 50")


def test_twin_demo_with_duration_nan_is_one_line():
    one_error_line(cli(["twin", "--demo", "--duration", "nan"]), "--duration",
                   "not a finite number")


def test_twin_plot_into_a_missing_folder_is_one_line(tmp_path):
    one_error_line(cli(["twin", "--demo", "--plot", str(tmp_path / "no" / "x.png")]), "--plot",
                   "does not exist")


def test_twin_plot_into_an_unwritable_folder_is_one_line(tmp_path):
    # /proc refuses new files even for root (a chmod 0o555 folder does not stop root)
    target = "/proc/tumourmimic-test.png"
    out = cli(["twin", "--demo", "--plot", target])
    one_error_line(out, "--plot")
    assert not os.path.exists(target)
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        one_error_line(cli(["twin", "--demo", "--plot", str(ro / "x.png")]), "--plot",
                       "not writable")


def test_strict_json_writes_no_nan_or_infinity():
    import numpy as np

    text = strict_json.dumps({"a": math.nan, "b": [np.float64("inf"), 1.5], "c": np.int64(3)})
    assert text == '{"a": null, "b": [null, 1.5], "c": 3}'


def _valve_map_file(tmp_path: Path, rig_text: str | None, *, identity: bool = True) -> Path:
    from tumourmimic.control.identification import nominal_valve_map
    from tumourmimic.rig import load_rig, parse_rig_toml

    rig = load_rig() if rig_text is None else parse_rig_toml(rig_text, "r.toml")
    vmap = nominal_valve_map(rig)
    if not identity:
        vmap.info.pop("rig_identity")
    path = tmp_path / "valves.toml"
    vmap.save(path)
    return path


def test_valve_map_from_another_rig_is_refused(tmp_path):
    other = _shipped("default_rig.toml").replace("stroke_mm = 50.0", "stroke_mm = 52.0")
    path = _valve_map_file(tmp_path, other)
    one_error_line(cli(["run", "--valves", str(path), "--trials", "1"]),
                   f"{path}: valve_map.rig_identity", "identified on rig", "not on this rig")


def test_valve_map_with_another_pressure_range_is_refused(tmp_path):
    # A map from a rig with a lower supply does not cover this rig's pressures (a wider
    # grid would, and is then refused by the identity check instead).
    other = _shipped("default_rig.toml").replace("supply_pressure_gauge_bar = 2.0",
                                                 "supply_pressure_gauge_bar = 1.0")
    path = _valve_map_file(tmp_path, other)
    one_error_line(cli(["run", "--valves", str(path), "--trials", "1"]),
                   f"{path}: valve_map.p_pa", "does not span")


def test_valve_map_without_rig_identity_is_refused(tmp_path):
    path = _valve_map_file(tmp_path, None, identity=False)
    one_error_line(cli(["run", "--valves", str(path), "--trials", "1"]),
                   f"{path}: valve_map.rig_identity", "carries no rig identity")


def test_valve_map_of_this_rig_is_accepted(tmp_path):
    from tumourmimic.control.valve_map import check_map_fits_rig, load_valve_map
    from tumourmimic.rig import load_rig

    path = _valve_map_file(tmp_path, None)
    check_map_fits_rig(load_valve_map(path), load_rig(), str(path))   # no error
