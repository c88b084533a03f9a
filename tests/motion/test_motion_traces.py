"""Trace import (CSV/TSV, IntERAct, Varian RPM), spline resampling, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from motion_helpers import (
    BAD_FILES,
    HEADER,
    ROWS,
    good_rows,
    scaled,
    vxp,
    vxp_rows,
    write,
)

from tumourmimic.errors import MotionParameterError, TraceFormatError
from tumourmimic.motion import (
    SeppenwooldeModel,
    Trace,
    check_feasibility,
    load_trace,
    parse_axis_map,
    write_samples_csv,
)

# ------------------------------------------------------------------ spline accuracy


def test_spline_derivatives_of_a_5hz_sine(tmp_path):
    """Quintic spline through a 5 Hz sine (period 4 s, 12 mm p-p) against the exact flag.

    Relative RMS errors over 2-58 s of a 60 s trace (the ends excluded, where the
    not-a-knot end conditions are less accurate), measured: position 4e-8, velocity
    4.7e-7, acceleration 9.3e-6, jerk 1.8e-4. The asserted bounds leave a factor ~2.
    """
    amp, w = 6.0, 2 * np.pi / 4.0
    tk = np.arange(0, 300.5) * 0.2
    lines = ["t [s],CC [mm]"] + [f"{t:.1f},{amp * np.sin(w * t):.17g}" for t in tk]
    trace = load_trace(write(tmp_path / "sine.csv", lines))
    assert trace.duration_s == pytest.approx(60.0)
    t = np.arange(2.0, 58.0, 0.002)
    flag = trace.flag_at(t)
    errors = []
    for j in range(4):
        exact = amp * w**j * np.sin(w * t + j * np.pi / 2)
        errors.append(np.sqrt(np.mean((flag[j, :, 2] - exact) ** 2) / np.mean(exact**2)))
    assert errors[0] < 1e-7
    assert errors[1] < 1e-6  # velocity
    assert errors[2] < 2e-5  # acceleration
    assert errors[3] < 4e-4  # jerk
    np.testing.assert_array_equal(flag[:, :, :2], 0.0)  # LR, AP not mapped: held at 0
    assert any("LR, AP held at 0" in n for n in trace.notes)


def test_spline_passes_through_samples_and_refuses_extrapolation(tmp_path):
    trace = load_trace(write(tmp_path / "a.csv", ["t,x,y,z", *good_rows(30)]))
    np.testing.assert_allclose(trace.flag_at(trace.t_s)[0], trace.position_mm, atol=1e-12)
    with pytest.raises(MotionParameterError, match="extrapolate"):
        trace.flag_at([trace.duration_s + 0.5])


def test_smoothing_spline_tames_noise():
    rng = np.random.default_rng(0)
    t = np.arange(0, 60, 0.2)
    pos = np.zeros((t.size, 3))
    pos[:, 2] = 6 * np.sin(2 * np.pi * t / 4) + rng.normal(0, 0.05, t.size)
    exact = Trace(t, pos)
    smooth = Trace(t, pos, smoothing_mm=0.05)
    grid = np.arange(1, 59, 0.01)
    assert smooth.flag_at(grid)[3].std() < 0.5 * exact.flag_at(grid)[3].std()


# ---------------------------------------------------------------------- formats


def test_interact_lung_trace(shared_data):
    trace = load_trace(shared_data / "lung_trace3_large_SI.txt")
    assert trace.duration_s == pytest.approx(1203.0, abs=0.5)
    assert trace.t_s.size == 6016
    pp = np.ptp(trace.position_mm, axis=0)
    assert pp[2] == pytest.approx(22.0, abs=1.0)  # CC from y, the large SI motion
    assert pp[0] < 5 and pp[1] < 10  # LR from x, AP from z: a few mm
    assert any("rotations ignored" in n for n in trace.notes)
    assert any("LR=x,AP=z,CC=y" in n for n in trace.notes)
    # The file is one 601.4 s recording played twice; the seam jumps 11.7 mm in CC in
    # 0.2 s, which the feasibility check reports as too fast.
    report = check_feasibility(trace.sample(50.0))
    seam = [v for v in report.violations if v.axis == "CC" and v.kind == "velocity"]
    assert seam and all(601.0 < v.t_start_s < 602.0 for v in seam)


def test_interact_axis_map_with_signs(tmp_path):
    path = write(tmp_path / "t.txt", [r.replace(",", " ") for r in good_rows(cols=7)])
    trace = load_trace(path, axes="LR=-y,AP=x,CC=-z")
    raw = np.loadtxt(path)
    np.testing.assert_allclose(
        trace.position_mm, np.column_stack([-raw[:, 2], raw[:, 1], -raw[:, 3]])
    )
    trace = load_trace(path, axes={"CC": "y"})
    np.testing.assert_allclose(trace.position_mm[:, 2], raw[:, 2])
    np.testing.assert_array_equal(trace.position_mm[:, :2], 0.0)


def test_csv_round_trip_through_export(tmp_path):
    samples = SeppenwooldeModel().sample(50.0, 8.0)
    path = tmp_path / "out.csv"
    write_samples_csv(samples, path)
    header = path.read_text().splitlines()[0]
    assert header.startswith("t [s],LR [mm],AP [mm],CC [mm],v_LR [mm/s]")
    back = load_trace(path)
    np.testing.assert_allclose(back.position_mm, samples.position_mm, atol=1e-8)
    assert any("LR=lr,AP=ap,CC=cc" in n for n in back.notes)


def test_tsv_with_units_in_brackets_and_ms_time(tmp_path):
    rows = []
    for r in good_rows(25):
        t, *rest = r.split(",")
        rows.append("\t".join([f"{float(t) * 1000:.3f}", *rest]))
    trace = load_trace(write(tmp_path / "a.tsv", ["time [ms]\tLR (mm)\tAP_mm\tSI", *rows]))
    assert trace.duration_s == pytest.approx(24 * 0.2)
    assert np.ptp(trace.position_mm[:, 2]) > 5


def test_varian_rpmvxp(tmp_path):
    path = write(tmp_path / "rpm.vxp", vxp(vxp_rows()))
    trace = load_trace(path)
    assert trace.t_offset_s == pytest.approx(111.424)
    assert trace.duration_s == pytest.approx(299 / 30, abs=0.01)
    assert np.ptp(trace.position_mm[:, 2]) == pytest.approx(10.0, abs=0.05)  # 1 cm -> mm
    assert any("dropped 2 of 300" in n for n in trace.notes)
    # Scale_factor=20 doubles the stored amplitude; the user scale multiplies again.
    path2 = write(tmp_path / "rpm2.vxp", vxp(vxp_rows(), scale_factor="20"))
    trace2 = load_trace(path2, axes="AP=-amplitude", scale=0.5)
    np.testing.assert_allclose(trace2.position_mm[:, 1], -trace.position_mm[:, 2])
    np.testing.assert_array_equal(trace2.position_mm[:, 2], 0.0)


def test_vxp_15_rows_with_six_fields(tmp_path):
    rows = [r.rsplit(",", 1)[0] for r in vxp_rows()]
    trace = load_trace(write(tmp_path / "old.vxp", vxp(rows)))
    assert trace.t_s.size == 298


def test_axis_map_parsing():
    cols = ["x", "y", "z"]
    assert parse_axis_map("LR=x, ap=-z ,CC=+y", cols) == {
        "LR": ("x", 1.0),
        "AP": ("z", -1.0),
        "CC": ("y", 1.0),
    }
    assert parse_axis_map("SI=y", cols) == {"CC": ("y", 1.0)}
    for bad, fragment in [
        ("LR=x,LR=y", "twice"),
        ("XX=x", "unknown axis"),
        ("LR=w", "not in the file"),
        ("LR", "AXIS=COLUMN"),
    ]:
        with pytest.raises(MotionParameterError, match=fragment) as info:
            parse_axis_map(bad, cols)
        assert info.value.source == "axes"
    with pytest.raises(MotionParameterError, match="give an axis map"):
        parse_axis_map(None, ["a", "b"])


# -------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("name", "lines", "line", "fragment"), BAD_FILES, ids=[b[0] for b in BAD_FILES]
)
def test_bad_files_raise_trace_format_error(tmp_path, name, lines, line, fragment):
    path = write(tmp_path / name, lines)
    with pytest.raises(TraceFormatError) as info:
        load_trace(path)
    err = info.value
    assert err.source == str(path)
    assert fragment in err.message
    if line is not None:
        assert err.line == line
        assert f"line {line}:" in str(err)


def test_missing_file_and_non_text(tmp_path):
    with pytest.raises(TraceFormatError, match="no such file"):
        load_trace(tmp_path / "absent.csv")
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"\xff\xfe\x00\x81" * 20)
    with pytest.raises(TraceFormatError, match="not a text file"):
        load_trace(binary)


def test_still_target_passes_with_check_units_off(tmp_path):
    path = write(tmp_path / "still.csv", [HEADER, *scaled(ROWS, 0.05)])
    trace = load_trace(path, check_units=False)
    assert np.ptp(trace.position_mm[:, 2]) < 1.0


def test_bad_scale_and_offset(tmp_path):
    path = write(tmp_path / "a.csv", [HEADER, *ROWS])
    with pytest.raises(MotionParameterError) as info:
        load_trace(path, scale=0.0)
    assert info.value.source == "scale"
    with pytest.raises(MotionParameterError) as info:
        load_trace(path, offset_mm=(1.0, 2.0))
    assert info.value.source == "offset_mm"
    shifted = load_trace(path, offset_mm=(1.0, 2.0, 3.0))
    base = load_trace(path)
    np.testing.assert_allclose(shifted.position_mm - base.position_mm, [[1.0, 2.0, 3.0]] * 20)
