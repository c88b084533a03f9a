"""Results files: atomic writes and the HDF5/CSV layout."""

from __future__ import annotations

import csv

import h5py
import numpy as np
import pytest

from tumourmimic.errors import ResultsFileError
from tumourmimic.io.atomic import atomic_path, write_text_atomic
from tumourmimic.io.results import write_metrics_csv, write_results_h5


def test_interrupted_write_keeps_previous_file(tmp_path):
    target = tmp_path / "results.txt"
    write_text_atomic(target, "complete old content\n")
    with pytest.raises(KeyboardInterrupt), atomic_path(target) as tmp:
        tmp.write_text("half of the new cont")
        raise KeyboardInterrupt
    assert target.read_text() == "complete old content\n"
    assert [p.name for p in tmp_path.iterdir()] == ["results.txt"]


def test_interrupted_first_write_leaves_nothing(tmp_path):
    target = tmp_path / "new.h5"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        with h5py.File(tmp, "w") as f:
            f["x"] = np.arange(3)
        raise RuntimeError("simulated crash")
    assert list(tmp_path.iterdir()) == []


def test_missing_directory_is_a_clear_error(tmp_path):
    with pytest.raises(ResultsFileError, match="does not exist"):
        write_text_atomic(tmp_path / "nope" / "a.txt", "x")


def test_h5_layout_round_trips(tmp_path):
    t = np.linspace(0, 1, 11)
    trials = [{"t": t, "r_ref": np.zeros((11, 3))}, {"t": t, "r_ref": np.ones((11, 3))}]
    attrs = [{"rms_mm": 0.1}, {"rms_mm": 0.05}]
    units = {"t": ("s", "time"), "r_ref": ("m", "reference end effector")}
    path = tmp_path / "run.h5"
    write_results_h5(path, {"controller": "cascaded", "settle_time_s": 4.0}, trials, attrs,
                     units, events=[{"trial": 2, "action": "rollback"}])
    with h5py.File(path) as f:
        assert f.attrs["controller"] == "cascaded"
        assert list(f) == ["events", "trial_001", "trial_002"]
        np.testing.assert_array_equal(f["trial_002/r_ref"][:], np.ones((11, 3)))
        assert f["trial_001/t"].attrs["unit"] == "s"
        assert f["trial_002"].attrs["rms_mm"] == pytest.approx(0.05)
        assert "rollback" in f["events"].attrs["event_000"]


def test_metrics_csv_flattens_axes(tmp_path):
    rows = [{"trial": 1, "rms_mm": 0.1, "rms_axis_mm": {"LR": 0.01, "AP": 0.02, "CC": 0.09}}]
    path = tmp_path / "m.csv"
    write_metrics_csv(path, rows)
    with open(path) as fh:
        got = list(csv.DictReader(fh))
    assert got[0]["rms_axis_CC_mm"] == "0.09"
    assert got[0]["trial"] == "1"
