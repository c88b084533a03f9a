r"""Tables of sampled signals in the files a real-time target reads and writes.

A :class:`SignalTable` is a set of named signals sampled at the same instants, each
``(N,)`` or ``(N, k)``, with a unit per signal and a few metadata strings. It is what a
plan, a desired trajectory and a trial recording are. On disk (``fmt``):

``mat``
    MATLAB v5 (:func:`scipy.io.savemat`): one variable per column (``N x 1`` double), a
    struct ``units`` (column name -> unit) and a struct ``meta``.
``mat73``
    MATLAB v7.3 (HDF5 with the MATLAB user block, written with h5py), the same
    variables as ``mat``.
``dspace``
    MATLAB v7.3 laid out like a dSPACE ControlDesk measurement export: one struct
    variable with ``X`` (the time axis: ``Name``, ``Type``, ``Unit``, ``Data``) and the
    struct array ``Y(i)`` (``Name``, ``Type``, ``Path``, ``Unit``, ``XIndex``, ``Data``,
    one per column), plus ``Description`` holding the metadata.
``csv``
    Comment lines ``# key: value`` (metadata), one header row naming every column with
    its unit, ``name [unit]``, then one row per sample (``repr`` precision, so a written
    table reads back bit for bit).
``h5``
    HDF5 laid out like ``results.h5`` (:mod:`tumourmimic.io.results`): one group
    ``trial_NNN`` (or ``plan``) holding a dataset per signal with ``unit`` and
    ``description`` attributes, metadata as root attributes.

Column names of multi-column signals: cylinder quantities (``x_meas`` ...) take the
cylinder number, ``x_meas1``, ``x_meas2``, ``x_meas3``; end-effector quantities the axis,
``r_true_LR``, ``r_true_AP``, ``r_true_CC``; chamber quantities the chamber,
``p_d_1A`` ... ``p_d_3B``; any other the column number. :func:`read_columns` reads any of
the formats above, and files written by others in the same spirit (a ControlDesk export,
in v5 or v7.3, a CSV with a preamble and another separator such as a TwinCAT Scope
export), into flat columns under those names.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import scipy.io

from tumourmimic.errors import TumourMimicError
from tumourmimic.io.atomic import atomic_path, write_text_atomic

# FORMATS and SUFFIX belong to this module's interface; they live apart so that the command
# line can offer them without importing h5py and scipy.
from tumourmimic.io.table_formats import FORMATS, SUFFIX  # noqa: F401

CYLINDER_SUFFIXES = ("1", "2", "3")
AXIS_SUFFIXES = ("_LR", "_AP", "_CC")
CHAMBER_SUFFIXES = ("_1A", "_1B", "_2A", "_2B", "_3A", "_3B")
_END_EFFECTOR = ("r_ref", "r_true", "r_meas")


class RecordingError(TumourMimicError):
    """A recording, plan or desired-trajectory file that cannot be read or is unfit."""


def column_suffixes(name: str, k: int) -> tuple[str, ...]:
    """Suffixes of the ``k`` columns of signal ``name`` (see the module docstring)."""
    if k == 3 and name in _END_EFFECTOR:
        return AXIS_SUFFIXES
    if k == 3:
        return CYLINDER_SUFFIXES
    if k == 6:
        return CHAMBER_SUFFIXES
    return tuple(str(j + 1) for j in range(k))


@dataclass
class SignalTable:
    """Signals sampled at the same instants, with units and metadata.

    Attributes
    ----------
    signals : name -> ndarray (N,) or (N, k), float64
    units : name -> unit string (SI: "s", "m", "m/s", "Pa", "1" ...)
    descriptions : name -> one line
    meta : key -> str, int or float (plan hash, trial number, motion ...)
    group : the HDF5 group name (``trial_001``, ``plan``)
    """

    signals: dict[str, np.ndarray]
    units: dict[str, str]
    descriptions: dict[str, str] = field(default_factory=dict)
    meta: dict[str, str | int | float] = field(default_factory=dict)
    group: str = "trial_001"

    def columns(self) -> dict[str, tuple[np.ndarray, str]]:
        """Flat columns: name -> ((N,) array, unit)."""
        out: dict[str, tuple[np.ndarray, str]] = {}
        for name, arr in self.signals.items():
            a = np.asarray(arr, dtype=np.float64)
            unit = self.units.get(name, "")
            if a.ndim == 1:
                out[name] = (a, unit)
            else:
                for j, suffix in enumerate(column_suffixes(name, a.shape[1])):
                    out[name + suffix] = (np.ascontiguousarray(a[:, j]), unit)
        return out


@dataclass
class Columns:
    """What :func:`read_columns` found: flat columns, units, metadata, the format."""

    data: dict[str, np.ndarray]
    units: dict[str, str]
    meta: dict[str, str]
    fmt: str
    path: Path


def write_table(path: str | Path, table: SignalTable, fmt: str) -> Path:
    """Write ``table`` to ``path`` in format ``fmt`` (atomically); returns the path."""
    path = Path(path)
    if fmt == "csv":
        write_text_atomic(path, _csv_text(table))
    elif fmt == "mat":
        with atomic_path(path) as tmp:
            scipy.io.savemat(tmp, _mat_variables(table), format="5", oned_as="column",
                             do_compression=True, long_field_names=True)
    elif fmt == "mat73":
        with atomic_path(path) as tmp:
            _write_mat73(tmp, table)
    elif fmt == "dspace":
        with atomic_path(path) as tmp:
            _write_dspace(tmp, table, _identifier(path.stem))
    elif fmt == "h5":
        with atomic_path(path) as tmp:
            _write_h5(tmp, table)
    else:
        raise ValueError(f"unknown format {fmt!r}; use one of {', '.join(FORMATS)}")
    return path


# ------------------------------------------------------------------------------ writers


def _identifier(text: str) -> str:
    ident = re.sub(r"\W", "_", text)
    return ident if ident and (ident[0].isalpha()) else "rec_" + ident


def _mat_variables(table: SignalTable) -> dict[str, object]:
    cols = table.columns()
    out: dict[str, object] = {name: arr[:, None] for name, (arr, _) in cols.items()}
    out["units"] = {name: unit for name, (_, unit) in cols.items()}
    out["meta"] = {k: (str(v) if isinstance(v, str) else v) for k, v in table.meta.items()}
    return out


def _csv_text(table: SignalTable) -> str:
    cols = table.columns()
    buf = io.StringIO()
    for key, value in table.meta.items():
        text = str(value).replace("\n", " ")
        buf.write(f"# {key}: {text}\n")
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([f"{name} [{unit}]" for name, (_, unit) in cols.items()])
    data = np.column_stack([arr for arr, _ in cols.values()])
    for row in data:
        writer.writerow([repr(float(v)) for v in row])
    return buf.getvalue()


def _write_h5(path: Path, table: SignalTable) -> None:
    with h5py.File(path, "w") as f:
        for key, value in table.meta.items():
            f.attrs[key] = value
        g = f.create_group(table.group)
        for name, arr in table.signals.items():
            ds = g.create_dataset(name, data=np.asarray(arr, dtype=np.float64),
                                  compression="gzip", compression_opts=4, shuffle=True)
            ds.attrs["unit"] = table.units.get(name, "")
            ds.attrs["description"] = table.descriptions.get(name, "")


# MATLAB v7.3: an HDF5 file with a 512-byte user block whose text MATLAB checks. Arrays are
# stored transposed (MATLAB is column-major): an N x 1 column is an HDF5 (1, N) dataset.
_MAT73_HEADER = (b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created by: tumourmimic "
                 b"HDF5 schema 1.00 .")


def _mat73_file(path: Path) -> h5py.File:
    return h5py.File(path, "w", userblock_size=512, libver="earliest")


def _finish_mat73(path: Path) -> None:
    header = _MAT73_HEADER.ljust(116) + b"\x00" * 8 + b"\x00\x02" + b"IM"
    with open(path, "r+b") as fh:
        fh.write(header.ljust(512, b"\x00"))


def _put_double(parent: h5py.Group, name: str, values: np.ndarray) -> h5py.Dataset:
    ds = parent.create_dataset(name, data=np.asarray(values, dtype=np.float64).reshape(1, -1))
    ds.attrs["MATLAB_class"] = np.bytes_("double")
    return ds


def _put_char(parent: h5py.Group, name: str, text: str) -> h5py.Dataset:
    codes = np.array([ord(c) for c in text] or [0], dtype=np.uint16).reshape(-1, 1)
    if not text:
        ds = parent.create_dataset(name, data=np.zeros(2, dtype=np.uint64))
        ds.attrs["MATLAB_empty"] = np.uint8(1)
    else:
        ds = parent.create_dataset(name, data=codes)
    ds.attrs["MATLAB_class"] = np.bytes_("char")
    ds.attrs["MATLAB_int_decode"] = np.int32(2)
    return ds


def _put_value(parent: h5py.Group, name: str, value: object) -> None:
    if isinstance(value, str):
        _put_char(parent, name, value)
    else:
        _put_double(parent, name, np.atleast_1d(np.asarray(value, dtype=np.float64)))


def _set_fields(g: h5py.Group, fields) -> None:
    """The ``MATLAB_fields`` attribute of a struct: a vlen array of single characters."""
    names = list(fields)
    arr = np.empty(len(names), dtype=object)
    for j, name in enumerate(names):
        arr[j] = np.array(list(name), dtype="S1")
    g.attrs.create("MATLAB_fields", arr, dtype=h5py.vlen_dtype(np.dtype("S1")))


def _struct(parent: h5py.Group, name: str, fields: Mapping[str, object]) -> h5py.Group:
    g = parent.create_group(name)
    g.attrs["MATLAB_class"] = np.bytes_("struct")
    _set_fields(g, fields)
    for key, value in fields.items():
        _put_value(g, key, value)
    return g


def _write_mat73(path: Path, table: SignalTable) -> None:
    cols = table.columns()
    with _mat73_file(path) as f:
        for name, (arr, _) in cols.items():
            _put_double(f, name, arr)
        _struct(f, "units", {name: unit for name, (_, unit) in cols.items()})
        _struct(f, "meta", dict(table.meta))
    _finish_mat73(path)


def _write_dspace(path: Path, table: SignalTable, var: str) -> None:
    cols = table.columns()
    if "t" not in cols:
        raise ValueError("a ControlDesk-style export needs a time column 't'")
    t, t_unit = cols.pop("t")
    with _mat73_file(path) as f:
        refs = f.create_group("#refs#")
        top = f.create_group(var)
        top.attrs["MATLAB_class"] = np.bytes_("struct")
        _set_fields(top, ("X", "Y", "Description"))
        x = top.create_group("X")
        x.attrs["MATLAB_class"] = np.bytes_("struct")
        _set_fields(x, ("Name", "Type", "Unit", "Data"))
        _put_char(x, "Name", "t")
        _put_char(x, "Type", "Time")
        _put_char(x, "Unit", t_unit)
        _put_double(x, "Data", t)
        # Y is a 1 x n struct array: each field a column of references, one per element.
        y = top.create_group("Y")
        y.attrs["MATLAB_class"] = np.bytes_("struct")
        fields = ("Name", "Type", "Path", "Unit", "XIndex", "Data")
        _set_fields(y, fields)
        per_field: dict[str, list[h5py.Reference]] = {fld: [] for fld in fields}
        for j, (name, (arr, unit)) in enumerate(cols.items()):
            values: dict[str, object] = {"Name": name, "Type": "Y",
                                         "Path": f"Model Root/tumourmimic/{name}",
                                         "Unit": unit, "XIndex": 1.0, "Data": arr}
            for fld in fields:
                key = f"Y{j}_{fld}"
                _put_value(refs, key, values[fld])
                per_field[fld].append(refs[key].ref)
        for fld in fields:
            ds = y.create_dataset(fld, data=np.array(per_field[fld], dtype=h5py.ref_dtype)
                                  .reshape(-1, 1), dtype=h5py.ref_dtype)
            ds.attrs["MATLAB_class"] = np.bytes_("cell")
        _struct(top, "Description", {k: str(v) for k, v in table.meta.items()})
    _finish_mat73(path)


# ------------------------------------------------------------------------------ readers


def read_columns(path: str | Path) -> Columns:
    """Read a table in any of the formats of the module docstring as flat columns.

    Raises
    ------
    RecordingError
        The file is missing or not readable as one of them, naming the file.
    """
    path = Path(path)
    where = str(path)
    if not path.is_file():
        raise RecordingError("file not found" if not path.exists() else "is not a file",
                             source=where)
    suffix = path.suffix.lower()
    try:
        if suffix in (".csv", ".txt", ".tsv"):
            return _read_csv(path)
        if suffix in (".h5", ".hdf5"):
            return _read_h5(path)
        if suffix == ".mat":
            if h5py.is_hdf5(path):
                return _read_mat73(path)
            return _read_mat5(path)
    except RecordingError:
        raise
    except Exception as err:
        # scipy and h5py raise many kinds of errors on a damaged or foreign file; each is
        # the user's file, not a bug here, and gets the one-line error.
        raise RecordingError(f"cannot read the file: {type(err).__name__}: {err}",
                             source=where) from None
    raise RecordingError(f"unknown file type {suffix!r}: use .mat, .csv or .h5", source=where)


def _add_column(data: dict[str, np.ndarray], units: dict[str, str], name: str,
                arr: np.ndarray, unit: str) -> None:
    a = np.asarray(arr)
    if a.dtype.kind not in "fiub" or a.size < 2:
        return
    a = a.astype(np.float64)
    if a.ndim == 2 and 1 in a.shape:
        a = a.reshape(-1)
    if a.ndim == 1:
        data[name] = a
        units[name] = unit
    elif a.ndim == 2:
        for j, suffix in enumerate(column_suffixes(name, a.shape[1])):
            data[name + suffix] = np.ascontiguousarray(a[:, j])
            units[name + suffix] = unit


def _text(value: object) -> str:
    """A MATLAB char value as str (scipy gives an empty array for '')."""
    if isinstance(value, np.ndarray):
        return "" if value.size == 0 else str(value.reshape(-1)[0]) if value.dtype.kind in "US" \
            else str(value)
    return str(value) if value is not None else ""


def _signal_name(text: str) -> str:
    """A ControlDesk signal name: quotes stripped; ``Path/Block\\name`` -> full text."""
    return text.strip().strip('"').strip()


def _dspace_from_records(x_name: str, x_unit: str, x_data: np.ndarray,
                         ys: list[dict[str, object]], meta: dict[str, str],
                         path: Path, fmt: str) -> Columns:
    data: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    x_name, x_unit = _text(x_name), _text(x_unit)
    _add_column(data, units, _signal_name(x_name) or "t", x_data, x_unit)
    # the time axis also answers to "t" unless a signal has that name
    t_name = _signal_name(x_name) or "t"
    for y in ys:
        name = _signal_name(_text(y.get("Name", "")))
        if not name:
            continue
        _add_column(data, units, name, np.asarray(y.get("Data")), _text(y.get("Unit", "")))
        # a signal is also found by the last part of its name or block path
        for alias in (re.split(r"[/\\]", name)[-1], re.split(r"[/\\]",
                                                              _text(y.get("Path", "")))[-1]):
            alias = _signal_name(alias)
            if alias and alias not in data and name in data:
                data[alias] = data[name]
                units[alias] = units[name]
    if "t" not in data and t_name in data:
        data["t"] = data[t_name]
        units["t"] = units[t_name]
    return Columns(data, units, meta, fmt, path)


def _read_mat5(path: Path) -> Columns:
    mat = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False,
                           chars_as_strings=True)
    variables = {k: v for k, v in mat.items() if not k.startswith("__")}
    for value in variables.values():
        if isinstance(value, scipy.io.matlab.mat_struct) and {"X", "Y"} <= set(
                value._fieldnames):
            x = value.X
            x = x[0] if isinstance(x, np.ndarray) else x
            ys_raw = value.Y
            ys_list = list(np.atleast_1d(ys_raw))
            ys = [{f: getattr(y, f) for f in y._fieldnames} for y in ys_list]
            meta = {}
            desc = getattr(value, "Description", None)
            if isinstance(desc, scipy.io.matlab.mat_struct):
                meta = {f: _text(getattr(desc, f)) for f in desc._fieldnames}
            return _dspace_from_records(_text(getattr(x, "Name", "t")),
                                        _text(getattr(x, "Unit", "")),
                                        np.asarray(x.Data), ys, meta, path, "dspace")
    units_var = variables.pop("units", None)
    meta_var = variables.pop("meta", None)
    unit_map: dict[str, str] = {}
    if isinstance(units_var, scipy.io.matlab.mat_struct):
        unit_map = {f: _text(getattr(units_var, f)) for f in units_var._fieldnames}
    meta: dict[str, str] = {}
    if isinstance(meta_var, scipy.io.matlab.mat_struct):
        meta = {f: _text(getattr(meta_var, f)) for f in meta_var._fieldnames}
    data: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    for name, value in variables.items():
        if isinstance(value, np.ndarray):
            _add_column(data, units, name, value, unit_map.get(name, ""))
    return Columns(data, units, meta, "mat", path)


def _h5_text(obj: h5py.Dataset) -> str:
    if obj.attrs.get("MATLAB_empty", 0):
        return ""
    codes = np.asarray(obj[()]).reshape(-1)
    return "".join(chr(int(c)) for c in codes)


def _h5_value(f: h5py.File, obj: h5py.Dataset | h5py.Group) -> object:
    """A MATLAB v7.3 value: char -> str, numeric -> ndarray (MATLAB shape), struct -> dict."""
    if isinstance(obj, h5py.Group):
        return {k: _h5_value(f, obj[k]) for k in obj if k != "#refs#"}
    cls = obj.attrs.get("MATLAB_class", b"")
    cls = cls.decode() if isinstance(cls, bytes) else str(cls)
    if cls == "char":
        return _h5_text(obj)
    if obj.dtype == h5py.ref_dtype:
        return [_h5_value(f, f[r]) for r in np.asarray(obj[()]).reshape(-1)]
    if obj.attrs.get("MATLAB_empty", 0):
        return np.zeros(0)
    return np.asarray(obj[()]).T


def _struct_elements(value: dict[str, object]) -> list[dict[str, object]]:
    """The elements of a v7.3 struct array (fields holding lists of references)."""
    lengths = {len(v) for v in value.values() if isinstance(v, list)}
    if not lengths:
        return [value]
    n = max(lengths)
    return [{k: (v[j] if isinstance(v, list) else v) for k, v in value.items()}
            for j in range(n)]


def _read_mat73(path: Path) -> Columns:
    with h5py.File(path, "r") as f:
        names = [k for k in f if k != "#refs#"]
        for name in names:
            obj = f[name]
            if isinstance(obj, h5py.Group) and {"X", "Y"} <= set(obj):
                value = _h5_value(f, obj)
                assert isinstance(value, dict)
                x = _struct_elements(value["X"])[0]  # type: ignore[arg-type]
                ys = _struct_elements(value["Y"])  # type: ignore[arg-type]
                desc = value.get("Description")
                meta = ({k: str(v) for k, v in desc.items() if isinstance(v, str)}
                        if isinstance(desc, dict) else {})
                return _dspace_from_records(str(x.get("Name", "t")), str(x.get("Unit", "")),
                                            np.asarray(x.get("Data")), ys, meta, path,
                                            "dspace")
        data: dict[str, np.ndarray] = {}
        units: dict[str, str] = {}
        meta: dict[str, str] = {}
        unit_map: dict[str, str] = {}
        if "units" in f and isinstance(f["units"], h5py.Group):
            unit_map = {k: str(v) for k, v in _h5_value(f, f["units"]).items()}  # type: ignore[union-attr]
        if "meta" in f and isinstance(f["meta"], h5py.Group):
            for k, v in _h5_value(f, f["meta"]).items():  # type: ignore[union-attr]
                meta[k] = v if isinstance(v, str) else _number_text(v)
        for name in names:
            if name in ("units", "meta") or not isinstance(f[name], h5py.Dataset):
                continue
            value = _h5_value(f, f[name])
            if isinstance(value, np.ndarray):
                _add_column(data, units, name, value, unit_map.get(name, ""))
    return Columns(data, units, meta, "mat73", path)


def _number_text(v: object) -> str:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size == 1:
        x = float(a[0])
        return str(int(x)) if x.is_integer() else repr(x)
    return " ".join(repr(float(x)) for x in a)


def _read_h5(path: Path) -> Columns:
    with h5py.File(path, "r") as f:
        meta = {k: (v.decode() if isinstance(v, bytes) else str(v)) for k, v in f.attrs.items()}
        groups = [k for k in f if isinstance(f[k], h5py.Group) and k != "events"]
        datasets = [k for k in f if isinstance(f[k], h5py.Dataset)]
        if len(groups) > 1:
            raise RecordingError(f"holds {len(groups)} groups ({', '.join(groups)}); a "
                                 "recording holds one trial", source=str(path))
        parent = f[groups[0]] if groups else f
        names = list(parent) if groups else datasets
        data: dict[str, np.ndarray] = {}
        units: dict[str, str] = {}
        for name in names:
            obj = parent[name]
            if not isinstance(obj, h5py.Dataset):
                continue
            unit = obj.attrs.get("unit", "")
            unit = unit.decode() if isinstance(unit, bytes) else str(unit)
            _add_column(data, units, name, obj[()], unit)
        if groups:
            meta.setdefault("group", groups[0])
    return Columns(data, units, meta, "h5", path)


_UNIT_RE = re.compile(r"^(?P<name>.*?)\s*(?:\[(?P<u1>[^\]]*)\]|\((?P<u2>[^)]*)\))\s*$")


def _split_header(cell: str) -> tuple[str, str]:
    cell = cell.strip().strip('"').strip()
    m = _UNIT_RE.match(cell)
    if m:
        return m.group("name").strip(), (m.group("u1") if m.group("u1") is not None
                                         else m.group("u2") or "").strip()
    return cell, ""


def _read_csv(path: Path) -> Columns:
    text = path.read_text(encoding="utf-8-sig")
    lines = text.splitlines()
    meta: dict[str, str] = {}
    body: list[tuple[int, str]] = []
    for k, line in enumerate(lines, start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            key, sep, value = s[1:].partition(":")
            if sep:
                meta[key.strip()] = value.strip()
            continue
        if s.upper() == "EOF":
            continue
        body.append((k, line))
    if not body:
        raise RecordingError("holds no data rows", source=str(path))
    sample = "\n".join(line for _, line in body[-20:])
    delimiter = max((",", ";", "\t"), key=sample.count)
    decimal_comma = delimiter != ","

    def numbers(cells: list[str]) -> list[float] | None:
        out = []
        for c in cells:
            c = c.strip()
            if decimal_comma:
                c = c.replace(",", ".")
            try:
                out.append(float(c) if c else math.nan)
            except ValueError:
                return None
        return out

    rows = [(k, next(csv.reader([line], delimiter=delimiter))) for k, line in body]
    # the data block: the numeric rows at the end; the header: the last row before it
    # with as many cells
    end = len(rows)
    start = end
    while start > 0 and numbers(rows[start - 1][1]) is not None:
        start -= 1
    if start == end:
        raise RecordingError("holds no numeric data rows at its end", source=str(path))
    width = len(rows[start][1])
    header = None
    for k in range(start - 1, -1, -1):
        if len(rows[k][1]) == width:
            header = rows[k][1]
            break
    if header is None:
        raise RecordingError(f"no header row naming the {width} columns before the data "
                             f"(line {rows[start][0]})", source=str(path))
    values = []
    for k in range(start, end):
        line_no, cells = rows[k]
        if len(cells) != width:
            raise RecordingError(f"has {len(cells)} cells, the header {width}",
                                 source=str(path), line=line_no)
        values.append(numbers(cells))
    arr = np.array(values, dtype=np.float64)
    data: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    for j, cell in enumerate(header):
        name, unit = _split_header(cell)
        if name:
            data[name] = np.ascontiguousarray(arr[:, j])
            units[name] = unit
    return Columns(data, units, meta, "csv", path)
