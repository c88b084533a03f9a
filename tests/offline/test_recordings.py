"""Signal tables on disk: every format round-trips, MAT files open in scipy / h5py, and
files built by hand the way other tools write them are read correctly."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import scipy.io

from tumourmimic.io.recordings import (
    FORMATS,
    SUFFIX,
    RecordingError,
    SignalTable,
    read_columns,
    write_table,
)


def _table(n: int = 257) -> SignalTable:
    rng = np.random.default_rng(3)
    t = np.arange(n) * 1e-3 - 0.05
    sig = {"t": t, "x_d": rng.normal(size=(n, 3)) * 1e-3, "x_meas": rng.normal(size=(n, 3)),
           "r_true": rng.normal(size=(n, 3)), "p_meas": 1e5 + rng.normal(size=(n, 6)) * 1e4,
           "scalar_signal": np.pi * rng.normal(size=n)}
    units = {"t": "s", "x_d": "m", "x_meas": "m", "r_true": "m", "p_meas": "Pa",
             "scalar_signal": "1"}
    return SignalTable(sig, units, {"t": "time"}, {"plan_hash": "ab" * 32, "trial": 3,
                                                   "motion": "a motion, with commas"},
                       group="trial_003")


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_round_trips_bit_for_bit(tmp_path, fmt):
    table = _table()
    path = write_table(tmp_path / f"rec{SUFFIX[fmt]}", table, fmt)
    cols = read_columns(path)
    expected = table.columns()
    for name, (arr, unit) in expected.items():
        assert name in cols.data, name
        assert np.array_equal(cols.data[name], arr), name
        assert cols.units[name] == unit, name
    assert {"x_meas1", "x_meas3", "r_true_LR", "r_true_CC", "p_meas_1A", "p_meas_3B"} <= set(
        cols.data)
    assert cols.meta["plan_hash"] == "ab" * 32
    assert int(float(cols.meta["trial"])) == 3
    assert cols.meta["motion"] == "a motion, with commas"


def test_mat_v5_opens_in_scipy_with_a_units_table(tmp_path):
    path = write_table(tmp_path / "rec.mat", _table(), "mat")
    mat = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    assert mat["x_meas2"].shape == (257,)
    assert mat["units"].x_meas2 == "m" and mat["units"].p_meas_2B == "Pa"
    assert mat["meta"].plan_hash == "ab" * 32


@pytest.mark.parametrize("fmt", ["mat73", "dspace"])
def test_mat_v73_is_hdf5_with_the_matlab_header(tmp_path, fmt):
    path = write_table(tmp_path / "rec.mat", _table(), fmt)
    assert path.read_bytes()[:10] == b"MATLAB 7.3"
    with pytest.raises(NotImplementedError):
        scipy.io.loadmat(path)  # scipy says: v7.3, use h5py
    with h5py.File(path, "r") as f:
        if fmt == "mat73":
            assert f["x_meas1"].shape == (1, 257)
            assert f["x_meas1"].attrs["MATLAB_class"] == b"double"
        else:
            (var,) = [k for k in f if k != "#refs#"]
            y = f[var]["Y"]
            names = ["".join(chr(c) for c in f[r][()].ravel()) for r in y["Name"][()].ravel()]
            assert "x_meas3" in names and "t" not in names
            assert f[var]["X"]["Data"].shape == (1, 257)


def _controldesk_v5(path, t, signals):
    """A ControlDesk-style export as scipy writes a MATLAB struct: rec.X, rec.Y(i)."""
    y = np.zeros((1, len(signals)), dtype=[("Name", object), ("Type", object),
                                          ("Path", object), ("Unit", object),
                                          ("XIndex", object), ("Data", object)])
    for j, (name, (data, unit)) in enumerate(signals.items()):
        y[0, j] = (name, "Y", f"Model Root/Controller/{name}", unit, 1.0, data[None, :])
    x = {"Name": "Time", "Type": "Time", "Unit": "s", "Data": t[None, :]}
    scipy.io.savemat(path, {"capture_07": {"X": x, "Y": y, "Description": {"General": "x"}}})


def _controldesk_v73(path, t, signals):
    """The same export as MATLAB writes it in v7.3, built here with h5py directly."""
    def char(g, name, text):
        ds = g.create_dataset(name, data=np.array([ord(c) for c in text],
                                                  dtype=np.uint16)[:, None])
        ds.attrs["MATLAB_class"] = np.bytes_("char")
        return ds

    with h5py.File(path, "w", userblock_size=512) as f:
        refs = f.create_group("#refs#")
        top = f.create_group("Capture")
        top.attrs["MATLAB_class"] = np.bytes_("struct")
        x = top.create_group("X")
        x.attrs["MATLAB_class"] = np.bytes_("struct")
        char(x, "Name", "Time")
        char(x, "Unit", "s")
        x.create_dataset("Data", data=t[None, :]).attrs["MATLAB_class"] = np.bytes_("double")
        y = top.create_group("Y")
        y.attrs["MATLAB_class"] = np.bytes_("struct")
        cols: dict[str, list] = {"Name": [], "Unit": [], "Data": []}
        for j, (name, (data, unit)) in enumerate(signals.items()):
            cols["Name"].append(char(refs, f"n{j}", f'"Model Root/Ctrl/{name}"').ref)
            cols["Unit"].append(char(refs, f"u{j}", unit).ref)
            d = refs.create_dataset(f"d{j}", data=data[None, :])
            d.attrs["MATLAB_class"] = np.bytes_("double")
            cols["Data"].append(d.ref)
        for fld, refs_list in cols.items():
            y.create_dataset(fld, data=np.array(refs_list, dtype=h5py.ref_dtype)[:, None],
                             dtype=h5py.ref_dtype)
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, written by hand".ljust(128, b" "))


@pytest.mark.parametrize("build", [_controldesk_v5, _controldesk_v73])
def test_a_hand_built_controldesk_struct_is_read(tmp_path, build):
    t = np.arange(100) * 1e-3
    sig = {"PosCyl1": (np.sin(t), "mm"), "PosCyl2": (np.cos(t), "mm"),
           "Valve 1A": (t * 2.0, "")}
    path = tmp_path / "capture.mat"
    build(path, t, sig)
    cols = read_columns(path)
    assert cols.fmt == "dspace"
    assert np.array_equal(cols.data["t"], t)
    assert cols.units["t"] == "s"
    for name, (data, unit) in sig.items():
        assert np.array_equal(cols.data[name], data)
        assert cols.units[name] == unit
    if build is _controldesk_v73:
        # quoted block paths are found by their full text and their last part
        assert np.array_equal(cols.data["Model Root/Ctrl/PosCyl1"], sig["PosCyl1"][0])


def test_a_csv_with_a_preamble_semicolons_and_decimal_commas_is_read(tmp_path):
    # laid out like a TwinCAT Scope export: a block of settings, then one header row
    text = ("Name;Scope01\nStartRecord;128783093223690000\n\n"
            "Timestamp [ms];MAIN.pos1 [mm];MAIN.pos2 [mm]\n"
            "0;-1,25;0,5\n1;-1,5;0,75\n2;-1,75;1\nEOF\n")
    path = tmp_path / "scope.csv"
    path.write_text(text, encoding="utf-8")
    cols = read_columns(path)
    assert np.array_equal(cols.data["Timestamp"], [0.0, 1.0, 2.0])
    assert cols.units["Timestamp"] == "ms"
    assert np.array_equal(cols.data["MAIN.pos1"], [-1.25, -1.5, -1.75])
    assert cols.units["MAIN.pos2"] == "mm"


def test_unreadable_files_are_one_line_errors(tmp_path):
    with pytest.raises(RecordingError, match="file not found"):
        read_columns(tmp_path / "missing.mat")
    bad = tmp_path / "bad.mat"
    bad.write_bytes(b"not a mat file at all")
    with pytest.raises(RecordingError, match=r"bad\.mat: cannot read the file"):
        read_columns(bad)
    (tmp_path / "x.xyz").write_text("1")
    with pytest.raises(RecordingError, match="unknown file type"):
        read_columns(tmp_path / "x.xyz")
