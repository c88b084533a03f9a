"""``tumourmimic motion``: JSON and text output, files, and errors as one line + exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from motion_helpers import BAD_FILES, good_rows, write

from tumourmimic.cli import main
from tumourmimic.io.atomic import atomic_path
from tumourmimic.motion import load_trace

JSON_KEYS = {
    "duration_s",
    "samples",
    "rate_hz",
    "amplitude_mm",
    "peak_velocity_mm_s",
    "peak_acceleration_mm_s2",
    "feasible",
    "problems",
}


def _run(runner, args):
    return runner.invoke(main, ["motion", *args], catch_exceptions=False)


def test_default_json(cli_runner):
    result = _run(cli_runner, ["seppenwoolde", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert set(data) == JSON_KEYS
    assert data["duration_s"] == 60.0
    assert data["rate_hz"] == 500.0
    assert data["samples"] == 30001
    assert data["amplitude_mm"] == pytest.approx({"LR": 2.0, "AP": 4.0, "CC": 12.0}, abs=1e-4)
    assert set(data["peak_velocity_mm_s"]) == {"LR", "AP", "CC"}
    assert data["feasible"] is True and data["problems"] == []


def test_options_reach_the_model(cli_runner):
    args = ["cos6", "--period", "5", "--amplitude", "1,2,8", "--phase", "0,0.2,0"]
    args += ["--offset", "0,0,3", "--duration", "10", "--rate", "100", "--json"]
    data = json.loads(_run(cli_runner, args).stdout)
    assert data["samples"] == 1001
    assert data["amplitude_mm"]["CC"] == pytest.approx(8.0, abs=1e-3)
    # cos^6: peak velocity of b cos^6(pi t / tau) is 6 b w max|cos^5 sin|, w = pi / 5.
    x = np.linspace(0, np.pi, 200001)
    expected = 6 * 8.0 * np.pi / 5 * np.max(np.abs(np.cos(x) ** 5 * np.sin(x)))
    assert data["peak_velocity_mm_s"]["CC"] == pytest.approx(expected, rel=1e-3)


def test_infeasible_motion_lists_problems(cli_runner):
    data = json.loads(_run(cli_runner, ["sin", "--amplitude", "2,4,44", "--json"]).stdout)
    assert data["feasible"] is False
    assert data["problems"] and all("CC position" in p for p in data["problems"])


def test_summary_plot_and_export(cli_runner, tmp_path):
    plot, export = tmp_path / "m.png", tmp_path / "m.csv"
    args = ["--irregular", "--seed", "3", "--duration", "20", "--rate", "100", "--ramp", "3"]
    result = _run(cli_runner, [*args, "--plot", str(plot), "--export", str(export)])
    assert result.exit_code == 0, result.output
    text = result.stdout
    assert "seppenwoolde" in text and "irregular" in text and "feasible: yes" in text
    assert "peak-to-peak [mm]" in text
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    back = load_trace(export)
    assert back.t_s.size == 2001
    np.testing.assert_allclose(back.position_mm[0], back.position_mm[-1], atol=1e-9)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.csv", "m.png"]


def test_trace_file_through_cli(cli_runner, shared_data):
    path = shared_data / "lung_trace3_large_SI.txt"
    args = [str(path), "--start", "500", "--duration", "60", "--rate", "100", "--json"]
    data = json.loads(_run(cli_runner, args).stdout)
    assert data["duration_s"] == 60.0
    assert 15 < data["amplitude_mm"]["CC"] < 23
    text = _run(cli_runner, [str(path), "--duration", "20", "--rate", "50"]).stdout
    assert "rotations ignored" in text and "LR=x,AP=z,CC=y" in text


def _assert_one_line_error(result, *fragments):
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("tumourmimic: error: ")
    assert "Traceback" not in result.output
    for fragment in fragments:
        assert fragment in lines[0]


@pytest.mark.parametrize(
    ("name", "lines", "line", "fragment"), BAD_FILES, ids=[b[0] for b in BAD_FILES]
)
def test_bad_trace_files_through_cli(cli_runner, tmp_path, name, lines, line, fragment):
    path = write(tmp_path / name, lines)
    out = tmp_path / "out"
    out.mkdir()
    plot, export = out / "p.png", out / "e.csv"
    result = _run(cli_runner, [str(path), "--plot", str(plot), "--export", str(export)])
    where = f"{path}, line {line}:" if line is not None else f"{path}: "
    _assert_one_line_error(result, where, fragment)
    assert list(out.iterdir()) == []  # no output file, not even a temporary one


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["--period", "abc"], "--period"),
        (["--period", "0.1"], "--period"),
        (["--shape", "1.2"], "--shape"),
        (["--amplitude", "1,2"], "--amplitude"),
        (["--amplitude", "1,-2,3"], "--amplitude"),
        (["--phase", "0,x,0"], "--phase"),
        (["--offset", "nan,0,0"], "--offset"),
        (["--seed", "1.5"], "--seed"),
        (["sin", "--irregular"], "--irregular"),
        (["sin", "--shape", "2"], "--shape"),
        (["--axes", "LR=x"], "--axes"),
        (["--scale", "2"], "--scale"),
        (["--rate", "0"], "--rate"),
        (["--rate", "1e6", "--duration", "1e3"], "--rate"),
        (["--duration", "-5"], "--duration"),
        (["--start", "-1"], "--start"),
        (["--ramp", "40"], "--ramp"),
        (["--plot", "x.jpg"], "--plot"),
        (["--plot", "/nonexistent/dir/x.png"], "--plot"),
        (["--export", "x.txt"], "--export"),
        (["triangle"], "triangle"),   # the source the user typed, not the metavar
    ],
)
def test_bad_options_name_the_option(cli_runner, args, option):
    _assert_one_line_error(_run(cli_runner, args), f"error: {option}: ")


def test_bad_options_for_trace_files(cli_runner, tmp_path):
    path = write(tmp_path / "t.txt", ["0 0 0 0 0 0 0"])
    _assert_one_line_error(_run(cli_runner, [str(path), "--period", "4"]), "--period")
    good = write(tmp_path / "g.txt", [r.replace(",", " ") for r in good_rows(cols=7)])
    _assert_one_line_error(_run(cli_runner, [str(good), "--axes", "LR=q"]), "--axes")
    _assert_one_line_error(_run(cli_runner, [str(good), "--duration", "100"]), "--duration")
    _assert_one_line_error(_run(cli_runner, [str(good), "--start", "100"]), "--start")
    _assert_one_line_error(_run(cli_runner, [str(good), "--scale", "0"]), "--scale")


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "result.csv"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        Path(tmp).write_text("partial")
        raise RuntimeError("disk full")
    assert list(tmp_path.iterdir()) == []
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        Path(tmp).write_text("partial")
        raise RuntimeError("disk full")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["result.csv"]
