r"""Import of recorded motion traces and their smooth resampling.

Formats, chosen by the file extension:

``.csv`` / ``.tsv``
    Comma / tab separated, one header row naming the columns, optionally with units:
    ``t [s], x [mm], y [mm], z [mm]`` or ``time_s,LR_mm,AP_mm,CC_mm``. The time column is
    called ``t``, ``time`` or ``timestamp`` (unit s, or ms which is converted); position
    columns are in mm (no unit means mm). Lines starting with ``#`` and blank lines are
    skipped. Extra columns are allowed and ignored unless the axis map uses them.
``.txt``
    The IntERAct 6-DoF trace format: whitespace separated, no header, seven columns
    ``t [s] x [mm] y [mm] z [mm] rx [deg] ry [deg] rz [deg]``. The rotations cannot be
    reproduced by a translational mechanism; the importer ignores them and says so in
    :attr:`Trace.notes`.
``.vxp``
    Varian RPM: a ``[Header]`` section of ``key=value`` lines (``Scale_factor``, default
    10, scales the stored amplitude to cm as ``amplitude * Scale_factor / 10``), then a
    ``[Data]`` section of rows ``amplitude,phase,timestamp,validflag,ttlin,mark,ttlout``
    (VXP 1.6; VXP 1.5 rows have six fields) with the timestamp in ms. The 1-D amplitude
    (cm, converted to mm) drives one axis, CC by default. Samples with ``validflag < 0``
    (lost track, non-periodic breathing) are dropped and reported.

The **axis map** says which file column drives LR, AP and CC, and with which sign:
``"LR=x,AP=-z,CC=y"`` or ``{"LR": "x", "AP": "-z", "CC": "y"}``. Axes left out stay at
0 mm. Defaults: ``LR=x,AP=z,CC=y`` for columns x, y, z (the IntERAct convention, where y
is superior-inferior), the identity for columns named LR, AP, CC, and ``CC=amplitude``
for ``.vxp``.

Times are shifted so the trace starts at t = 0. The positions are then fitted with a
quintic interpolating B-spline (``scipy.interpolate.make_interp_spline``, k = 5,
not-a-knot ends): C4, so velocity, acceleration and jerk are continuous and are the
spline's exact derivatives. For a 5 Hz sine of period 4 s the relative RMS error of the
derivatives, away from the ends, is about 5e-7 (velocity), 1e-5 (acceleration) and 2e-4
(jerk); see ``tests/motion/test_motion_traces.py``. A smoothing spline (``smoothing_mm``) is
available for noisy traces.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import BSpline, make_interp_spline, splrep

from tumourmimic.errors import MotionParameterError, TraceFormatError
from tumourmimic.io.atomic import atomic_path
from tumourmimic.motion.trajectory import AXES, AXIS_INDEX, Motion, MotionSamples, as_times

#: Fewest samples a trace may have (a quintic spline needs 6; a breathing cycle 10 or so).
MIN_SAMPLES = 10
#: Extensions and the format each selects.
FORMATS: dict[str, str] = {".csv": "csv", ".tsv": "tsv", ".txt": "interact", ".vxp": "vxp"}
#: Below this largest peak-to-peak motion (mm) a trace is taken to be in m or cm.
MIN_PEAK_TO_PEAK_MM = 1.0
#: Above this absolute position (mm) a trace is taken to be in the wrong unit.
MAX_ABS_POSITION_MM = 200.0
#: Above this median sample interval (s) the time column is taken to be in ms.
MAX_SAMPLE_INTERVAL_S = 2.0

_INTERACT_COLUMNS = ("t", "x", "y", "z", "rx", "ry", "rz")
_VXP_LAYOUT = ("amplitude", "phase", "timestamp", "validflag", "ttlin", "mark", "ttlout")
_TIME_NAMES = ("t", "time", "timestamp")
_AXIS_ALIASES = {"LR": "LR", "AP": "AP", "CC": "CC", "SI": "CC"}
_LENGTH_UNITS = {"m": 1000.0, "cm": 10.0, "um": 1e-3, "µm": 1e-3}
_UNIT_RE = re.compile(
    r"^\s*(?P<name>.*?)\s*(?:[\[(]\s*(?P<bracket>[^\])]*?)\s*[\])]"
    r"|_(?P<suffix>mm|cm|m|um|s|ms|deg|rad))?\s*$",
    re.IGNORECASE,
)


@dataclass
class _Raw:
    """What a reader found: columns by (lower-case) name, and the line of every row."""

    path: str
    fmt: str
    columns: dict[str, np.ndarray]
    units: dict[str, str | None]
    labels: dict[str, str]
    lines: np.ndarray
    header_line: int | None
    notes: list[str] = field(default_factory=list)


def _error(raw_or_path: _Raw | str, message: str, line: int | None = None) -> TraceFormatError:
    path = raw_or_path.path if isinstance(raw_or_path, _Raw) else raw_or_path
    return TraceFormatError(message, source=path, line=line)


def _read_lines(path: str) -> list[str]:
    try:
        with open(path, encoding="utf-8-sig") as fh:
            return fh.read().splitlines()
    except UnicodeDecodeError:
        raise _error(path, "not a text file (it does not decode as UTF-8)") from None
    except OSError as err:
        raise _error(path, f"cannot read the file: {err.strerror}") from None


def _parse_row(path: str, fields: Sequence[str], lineno: int, names: Sequence[str]) -> list[float]:
    values = []
    for i, text in enumerate(fields):
        text = text.strip()
        if not text:
            raise _error(path, f"field {i + 1} ({names[i]}) is empty: a number is needed", lineno)
        try:
            value = float(text)
        except ValueError:
            raise _error(
                path, f"field {i + 1} ({names[i]}) is {text!r}, not a number", lineno
            ) from None
        if not math.isfinite(value):
            raise _error(
                path,
                f"field {i + 1} ({names[i]}) is {text}: every value must be a finite number",
                lineno,
            )
        values.append(value)
    return values


def _split_name(label: str) -> tuple[str, str | None]:
    match = _UNIT_RE.match(label)
    assert match is not None  # the pattern matches every string
    unit = match.group("bracket") or match.group("suffix")
    name = match.group("name").strip().lower() or label.strip().lower()
    return name, (unit.strip().lower() if unit else None)


def _read_delimited(path: str, fmt: str) -> _Raw:
    delimiter = "," if fmt == "csv" else "\t"
    header: list[str] | None = None
    header_line = None
    rows: list[list[float]] = []
    lines: list[int] = []
    for lineno, text in enumerate(_read_lines(path), start=1):
        if not text.strip() or text.lstrip().startswith("#"):
            continue
        fields = text.split(delimiter)
        if header is None:
            header = [f.strip() for f in fields]
            header_line = lineno
            if all(_is_number(f) for f in header):
                raise _error(
                    path,
                    f"no header row: a {fmt.upper()} trace starts with column names such "
                    "as 't [s], x [mm], y [mm], z [mm]' (headerless 7-column IntERAct "
                    "traces use the .txt extension)",
                    lineno,
                )
            if len(fields) < 2:
                raise _error(
                    path,
                    f"the header has a single column {text.strip()!r}; columns must be "
                    f"separated by {'commas' if fmt == 'csv' else 'tabs'}",
                    lineno,
                )
            continue
        if len(fields) != len(header):
            raise _error(
                path,
                f"ragged row: {len(fields)} fields where the header has {len(header)}",
                lineno,
            )
        rows.append(_parse_row(path, fields, lineno, header))
        lines.append(lineno)
    if header is None:
        raise _error(path, "the file is empty: no header and no numbers")
    names: list[str] = []
    units: dict[str, str | None] = {}
    labels: dict[str, str] = {}
    for label in header:
        name, unit = _split_name(label)
        if name in labels:
            raise _error(path, f"column name {name!r} appears twice in the header", header_line)
        names.append(name)
        units[name] = unit
        labels[name] = label
    data = np.array(rows, dtype=float).reshape(-1, len(names))
    columns = {name: data[:, i] for i, name in enumerate(names)}
    return _Raw(path, fmt, columns, units, labels, np.array(lines), header_line)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _read_interact(path: str) -> _Raw:
    rows: list[list[float]] = []
    lines: list[int] = []
    for lineno, text in enumerate(_read_lines(path), start=1):
        fields = text.split()
        if not fields:
            continue
        # A word where a number belongs says more ("no numbers") than the field count.
        _parse_row(path, fields, lineno, [*_INTERACT_COLUMNS, *(["extra"] * len(fields))])
        if len(fields) != len(_INTERACT_COLUMNS):
            raise _error(
                path,
                f"ragged row: {len(fields)} fields; the IntERAct format has 7 "
                "(t x y z rx ry rz, whitespace separated, no header)",
                lineno,
            )
        rows.append(_parse_row(path, fields, lineno, _INTERACT_COLUMNS))
        lines.append(lineno)
    data = np.array(rows, dtype=float).reshape(-1, len(_INTERACT_COLUMNS))
    columns = {name: data[:, i] for i, name in enumerate(_INTERACT_COLUMNS)}
    units: dict[str, str | None] = {"t": "s", "x": "mm", "y": "mm", "z": "mm"}
    units.update(rx="deg", ry="deg", rz="deg")
    labels = {name: name for name in _INTERACT_COLUMNS}
    raw = _Raw(path, "interact", columns, units, labels, np.array(lines), None)
    if data.shape[0]:
        ranges = ", ".join(f"{n} {np.ptp(columns[n]):.3g}" for n in ("rx", "ry", "rz"))
        raw.notes.append(
            f"rotations ignored (a translational mechanism cannot follow them); "
            f"peak-to-peak {ranges} deg"
        )
    return raw


def _read_vxp(path: str) -> _Raw:
    text_lines = _read_lines(path)
    first = next((i for i, s in enumerate(text_lines) if s.strip()), None)
    if first is None:
        raise _error(path, "the file is empty: an RPM .vxp file starts with [Header]")
    if text_lines[first].strip().lower() != "[header]":
        raise _error(
            path,
            f"not an RPM .vxp file: it must start with [Header], found "
            f"{text_lines[first].strip()[:40]!r}",
            first + 1,
        )
    header: dict[str, tuple[str, int]] = {}
    data_start = None
    for i in range(first + 1, len(text_lines)):
        line = text_lines[i].strip()
        if not line:
            continue
        if line.lower() == "[data]":
            data_start = i + 1
            break
        key, sep, value = line.partition("=")
        if not sep:
            raise _error(path, f"header line {line[:40]!r} is not key=value", i + 1)
        header[key.strip().lower()] = (value.strip(), i + 1)
    if data_start is None:
        raise _error(path, "no [Data] section after the [Header]")
    scale_cm = 1.0
    if "scale_factor" in header:
        value, lineno = header["scale_factor"]
        try:
            scale_cm = float(value) / 10.0
        except ValueError:
            raise _error(path, f"Scale_factor={value!r} is not a number", lineno) from None
        if not (math.isfinite(scale_cm) and scale_cm > 0):
            raise _error(path, f"Scale_factor={value} must be a positive number", lineno)
    if "data_layout" in header:
        value, lineno = header["data_layout"]
        layout = tuple(v.strip().lower() for v in value.split(","))
        if layout[:4] != _VXP_LAYOUT[:4]:
            raise _error(
                path,
                f"Data_layout={value} is not supported; expected it to start with "
                "amplitude,phase,timestamp,validflag",
                lineno,
            )
    rows: list[list[float]] = []
    lines: list[int] = []
    for i in range(data_start, len(text_lines)):
        line = text_lines[i].strip()
        if not line:
            continue
        fields = line.split(",")
        if len(fields) not in (6, 7):
            raise _error(
                path,
                f"ragged row: {len(fields)} fields; RPM data rows have 7 (VXP 1.6) or 6 "
                f"(VXP 1.5): {','.join(_VXP_LAYOUT)}",
                i + 1,
            )
        rows.append(_parse_row(path, fields[:4], i + 1, _VXP_LAYOUT))
        lines.append(i + 1)
    data = np.array(rows, dtype=float).reshape(-1, 4)
    raw_lines = np.array(lines)
    notes = []
    valid = data[:, 3] >= 0
    if not np.all(valid):
        notes.append(
            f"dropped {int(np.sum(~valid))} of {valid.size} samples with validflag < 0 "
            "(lost track or non-periodic breathing)"
        )
        data, raw_lines = data[valid], raw_lines[valid]
    columns = {"t": data[:, 2] * 1e-3, "amplitude": data[:, 0] * scale_cm * 10.0}
    units: dict[str, str | None] = {"t": "s", "amplitude": "mm"}
    labels = {"t": "timestamp [ms]", "amplitude": "amplitude [cm]"}
    raw = _Raw(path, "vxp", columns, units, labels, raw_lines, None, notes)
    raw.notes.append("RPM amplitude converted from cm to mm")
    return raw


def parse_axis_map(
    spec: str | Mapping[str, str] | None, columns: Sequence[str], default: str | None = None
) -> dict[str, tuple[str, float]]:
    """Parse an axis map against the columns a file has.

    Parameters
    ----------
    spec : str or mapping, optional
        ``"LR=x,AP=-z,CC=y"`` or ``{"LR": "x", "AP": "-z"}``; axes are LR, AP, CC (SI is
        accepted for CC), column names are matched case-insensitively, a leading ``-``
        flips the sign. ``None`` uses ``default``.
    columns : sequence of str
        The (lower-case) column names available.
    default : str, optional
        Map used when ``spec`` is None.

    Returns
    -------
    dict
        ``{axis: (column, sign)}`` for the driven axes only.

    Raises
    ------
    MotionParameterError
        Malformed map, unknown axis or column, an axis given twice (``source="axes"``).
    """
    if spec is None:
        if default is None:
            raise MotionParameterError(
                f"the file's columns ({', '.join(columns)}) do not say which is LR, AP, CC: "
                "give an axis map such as LR=x,AP=z,CC=y",
                source="axes",
            )
        spec = default
    items: list[tuple[str, str]]
    if isinstance(spec, str):
        items = []
        for part in spec.split(","):
            axis, sep, column = part.partition("=")
            if not sep or not axis.strip() or not column.strip():
                raise MotionParameterError(
                    f"{part.strip()!r} is not AXIS=COLUMN; write e.g. LR=x,AP=-z,CC=y",
                    source="axes",
                )
            items.append((axis, column))
    else:
        items = [(str(a), str(c)) for a, c in spec.items()]
    result: dict[str, tuple[str, float]] = {}
    for axis_text, column_text in items:
        axis = _AXIS_ALIASES.get(axis_text.strip().upper())
        if axis is None:
            raise MotionParameterError(
                f"unknown axis {axis_text.strip()!r}; the axes are LR, AP, CC", source="axes"
            )
        if axis in result:
            raise MotionParameterError(f"axis {axis} is given twice", source="axes")
        column = column_text.strip().lower()
        sign = 1.0
        if column[:1] in "+-":
            sign = -1.0 if column[0] == "-" else 1.0
            column = column[1:].strip()
        if column == "amp":
            column = "amplitude"
        if column not in columns:
            raise MotionParameterError(
                f"column {column!r} is not in the file; it has {', '.join(columns)}",
                source="axes",
            )
        result[axis] = (column, sign)
    if not result:
        raise MotionParameterError("the axis map drives no axis", source="axes")
    return result


def _default_map(raw: _Raw) -> str | None:
    names = set(raw.columns)
    if raw.fmt == "vxp":
        return "CC=amplitude"
    named = [
        f"{axis}={name}"
        for axis, name in (("LR", "lr"), ("AP", "ap"), ("CC", "cc"), ("CC", "si"))
        if name in names
    ]
    if named and not ("cc" in names and "si" in names):
        return ",".join(named)
    if {"x", "y", "z"} <= names:
        return "LR=x,AP=z,CC=y"
    return None


class Trace(Motion):
    """A recorded trace, mapped onto (LR, AP, CC) and fitted with a smooth spline.

    Build it with :func:`load_trace` or directly from arrays.

    Parameters
    ----------
    t_s : array-like, shape (N,)
        Sample times, s, strictly increasing; shifted so the trace starts at 0.
    position_mm : array-like, shape (N, 3)
        Positions per axis (LR, AP, CC), mm.
    source : str
        Description (the file name).
    notes : sequence of str
        What the import did that the user should know.
    smoothing_mm : float
        0 for the quintic interpolating spline; otherwise a quintic smoothing spline
        whose RMS deviation from the samples is about ``smoothing_mm`` per axis
        (``scipy.interpolate.splrep`` with ``s = N * smoothing_mm**2``).

    Attributes
    ----------
    t_s : ndarray, shape (N,)
        The samples' times, s (from 0).
    position_mm : ndarray, shape (N, 3)
        The samples, mm.
    t_offset_s : float
        Time of the first sample in the file, s.
    notes : tuple of str
    """

    def __init__(
        self,
        t_s: ArrayLike,
        position_mm: ArrayLike,
        *,
        source: str = "trace",
        notes: Sequence[str] = (),
        smoothing_mm: float = 0.0,
    ):
        t = np.asarray(t_s, dtype=float)
        pos = np.asarray(position_mm, dtype=float)
        if t.ndim != 1 or pos.shape != (t.size, 3):
            raise MotionParameterError(
                f"need t (N,) and positions (N, 3); got {t.shape} and {pos.shape}",
                source="position_mm",
            )
        if t.size < MIN_SAMPLES:
            raise MotionParameterError(
                f"a trace needs at least {MIN_SAMPLES} samples, got {t.size}", source="t_s"
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(pos))):
            raise MotionParameterError("trace values must be finite", source="position_mm")
        if np.any(np.diff(t) <= 0):
            raise MotionParameterError("trace times must increase strictly", source="t_s")
        if not (math.isfinite(smoothing_mm) and smoothing_mm >= 0):
            raise MotionParameterError(
                f"smoothing must be >= 0 mm, got {smoothing_mm}", source="smoothing_mm"
            )
        self.t_offset_s = float(t[0])
        self.t_s = t - t[0]
        self.position_mm = pos.copy()
        self.t_s.setflags(write=False)
        self.position_mm.setflags(write=False)
        self.source = source
        self.notes = tuple(notes)
        self.smoothing_mm = float(smoothing_mm)
        if smoothing_mm == 0:
            spline = make_interp_spline(self.t_s, self.position_mm, k=5)
            self._splines = [[spline.derivative(j) if j else spline for j in range(4)]]
        else:
            s = t.size * smoothing_mm**2
            self._splines = []
            for k in range(3):
                base = BSpline(*splrep(self.t_s, self.position_mm[:, k], k=5, s=s))
                self._splines.append([base.derivative(j) if j else base for j in range(4)])

    @property
    def sample_interval_s(self) -> float:
        """Median spacing of the samples, s."""
        return float(np.median(np.diff(self.t_s)))

    def flag_at(self, t_s: ArrayLike) -> np.ndarray:
        """Flag (4, N, 3) from the spline; ``t_s`` must lie in ``[0, duration_s]``."""
        t = as_times(t_s)
        end = float(self.t_s[-1])
        tol = 1e-9 * max(1.0, end)
        if t.size and (t.min() < -tol or t.max() > end + tol):
            raise MotionParameterError(
                f"the trace covers 0 to {end:g} s; asked for {t.min():g} to {t.max():g} s "
                "(a spline would extrapolate)",
                source="t_s",
            )
        t = np.clip(t, 0.0, end)
        out = np.empty((4, t.size, 3))
        if len(self._splines) == 1:
            for j, spline in enumerate(self._splines[0]):
                out[j] = spline(t)
        else:
            for k, per_axis in enumerate(self._splines):
                for j, spline in enumerate(per_axis):
                    out[j, :, k] = spline(t)
        return out

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    @property
    def description(self) -> str:
        return f"{self.source} ({self.t_s.size} samples, {self.duration_s:g} s)"


def load_trace(
    path: str | os.PathLike[str],
    *,
    axes: str | Mapping[str, str] | None = None,
    scale: float = 1.0,
    offset_mm: Sequence[float] = (0.0, 0.0, 0.0),
    smoothing_mm: float = 0.0,
    check_units: bool = True,
) -> Trace:
    """Read a trace file (see the module docstring for the formats) into a :class:`Trace`.

    Parameters
    ----------
    path : path-like
        ``.csv``, ``.tsv``, ``.txt`` (IntERAct) or ``.vxp`` (Varian RPM).
    axes : str or mapping, optional
        Axis map, e.g. ``"LR=x,AP=-z,CC=y"``; default depends on the columns.
    scale : float
        Multiplier applied to the mapped positions after reading them in mm (for
        ``.vxp``: after converting the amplitude from cm), e.g. the ratio of tumour to
        surface-marker motion.
    offset_mm : (3,) float
        Shift added to the positions per axis (LR, AP, CC) after scaling, mm, e.g. to
        centre a trace in the workspace. The unit checks look at the unshifted values.
    smoothing_mm : float
        See :class:`Trace`.
    check_units : bool
        Refuse traces that look like metres or cm (largest peak-to-peak below
        :data:`MIN_PEAK_TO_PEAK_MM`), or like a wrong unit or column (a position beyond
        :data:`MAX_ABS_POSITION_MM`). Turn off for a genuinely still target.

    Returns
    -------
    Trace

    Raises
    ------
    TraceFormatError
        Unknown extension, unreadable file, no header (CSV/TSV), no numbers, ragged rows,
        NaN or infinite values, non-increasing time, fewer than :data:`MIN_SAMPLES`
        samples, a time column that looks like ms, or positions that look like m or cm.
        It names the file and, where one is to blame, the line.
    MotionParameterError
        A bad axis map (``source="axes"``), scale or offset.
    """
    path_str = os.fspath(path)
    suffix = Path(path_str).suffix.lower()
    fmt = FORMATS.get(suffix)
    if fmt is None:
        raise _error(
            path_str,
            f"unknown extension {suffix or '(none)'!r}; traces are .csv or .tsv (with a "
            "header), .txt (IntERAct 7 columns) or .vxp (Varian RPM)",
        )
    if not Path(path_str).is_file():
        raise _error(path_str, "no such file")
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale != 0):
        raise MotionParameterError(
            f"the scale must be a non-zero number, got {scale}", source="scale"
        )
    offset = np.asarray(offset_mm, dtype=float).reshape(-1)
    if offset.size != 3 or not np.all(np.isfinite(offset)):
        raise MotionParameterError(
            "the offset needs three finite numbers (LR, AP, CC) in mm", source="offset_mm"
        )
    if fmt in ("csv", "tsv"):
        raw = _read_delimited(path_str, fmt)
    elif fmt == "interact":
        raw = _read_interact(path_str)
    else:
        raw = _read_vxp(path_str)
    return _build(raw, axes, float(scale), offset, smoothing_mm, check_units)


def _build(
    raw: _Raw,
    axes: str | Mapping[str, str] | None,
    scale: float,
    offset: np.ndarray,
    smoothing_mm: float,
    check_units: bool,
) -> Trace:
    n = raw.lines.size
    if n == 0:
        raise _error(raw, "no numbers: the file has no data rows", raw.header_line)
    time_name = next((name for name in _TIME_NAMES if name in raw.columns), None)
    if time_name is None:
        raise _error(
            raw,
            f"no time column: name one of {', '.join(_TIME_NAMES)} (in s); the header has "
            f"{', '.join(raw.labels.values())}",
            raw.header_line,
        )
    t = raw.columns[time_name]
    time_unit = raw.units.get(time_name)
    if time_unit == "ms":
        t = t * 1e-3
    elif time_unit not in (None, "s"):
        raise _error(
            raw,
            f"time column {raw.labels[time_name]!r} has unit {time_unit}; use s or ms",
            raw.header_line,
        )
    if n < MIN_SAMPLES:
        raise _error(
            raw,
            f"only {n} samples; a trace needs at least {MIN_SAMPLES} for a smooth spline",
            int(raw.lines[-1]),
        )
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = bad[0] + 1
        raise _error(
            raw,
            f"time does not increase: {t[i]:g} s after {t[i - 1]:g} s; sample times must "
            "increase strictly",
            int(raw.lines[i]),
        )
    median_dt = float(np.median(dt))
    if median_dt > MAX_SAMPLE_INTERVAL_S:
        raise _error(
            raw,
            f"the median time step is {median_dt:g}: time must be in s (this looks like "
            "ms; label the column 't [ms]' to convert)",
            int(raw.lines[1]),
        )
    mapping = parse_axis_map(
        axes,
        [c for c in raw.columns if c != time_name],
        _default_map(raw) if axes is None else None,
    )
    position = np.zeros((n, 3))
    for axis, (column, sign) in mapping.items():
        unit = raw.units.get(column)
        if unit in _LENGTH_UNITS:
            raise _error(
                raw,
                f"column {raw.labels[column]!r} is in {unit}; positions must be in mm "
                f"(multiply by {_LENGTH_UNITS[unit]:g} and label it mm)",
                raw.header_line,
            )
        if unit not in (None, "mm"):
            raise _error(
                raw,
                f"column {raw.labels[column]!r} has unit {unit}; an axis needs a position in mm",
                raw.header_line,
            )
        position[:, AXIS_INDEX[axis]] = sign * scale * raw.columns[column]
    if check_units:
        _check_units(raw, position, mapping)
    notes = list(raw.notes)
    used = ",".join(f"{a}={'-' if s < 0 else ''}{c}" for a, (c, s) in mapping.items())
    notes.append(f"axis map {used}" + (" (default)" if axes is None else ""))
    still = [a for a in AXES if a not in mapping]
    if still:
        notes.append(f"{', '.join(still)} held at 0 mm (not in the axis map)")
    if scale != 1.0:
        notes.append(f"positions scaled by {scale:g}")
    if np.any(offset):
        position += offset
        notes.append("positions shifted by (" + ",".join(f"{v:g}" for v in offset) + ") mm")
    return Trace(t, position, source=Path(raw.path).name, notes=notes, smoothing_mm=smoothing_mm)


def _check_units(raw: _Raw, position: np.ndarray, mapping: Mapping[str, tuple[str, float]]) -> None:
    driven = [AXIS_INDEX[a] for a in mapping]
    pp = np.ptp(position[:, driven], axis=0)
    biggest = float(pp.max())
    absolute = np.abs(position[:, driven])
    row, col = np.unravel_index(int(np.argmax(absolute)), absolute.shape)
    line = int(raw.lines[row])
    if biggest < MIN_PEAK_TO_PEAK_MM:
        unit = "metres" if biggest < 0.1 else "cm"
        raise _error(
            raw,
            f"the largest peak-to-peak motion is {biggest:.3g}, far below a breathing trace "
            f"in mm (at least {MIN_PEAK_TO_PEAK_MM:g} mm); the values look like {unit}: "
            "convert them to mm",
            line,
        )
    if absolute[row, col] > MAX_ABS_POSITION_MM:
        raise _error(
            raw,
            f"position {position[row, driven[col]]:.6g} on {AXES[driven[col]]} is beyond "
            f"{MAX_ABS_POSITION_MM:g} mm: the values are not mm (um?) or the axis map picks "
            "the wrong column",
            line,
        )


def write_samples_csv(samples: MotionSamples, path: str | os.PathLike[str]) -> None:
    """Write samples as CSV, atomically, in a form :func:`load_trace` reads back.

    Columns: ``t [s]``, ``LR [mm]``, ``AP [mm]``, ``CC [mm]``, then velocity
    ``v_LR [mm/s]`` ..., acceleration ``a_LR [mm/s^2]`` ... and jerk ``j_LR [mm/s^3]``.

    Raises
    ------
    ResultsFileError
        If the file cannot be written; no partial file is left behind.
    """
    header = ["t [s]"]
    for prefix, unit in (("", "mm"), ("v_", "mm/s"), ("a_", "mm/s^2"), ("j_", "mm/s^3")):
        header += [f"{prefix}{axis} [{unit}]" for axis in AXES]
    table = np.column_stack([samples.t_s, *samples.flag_mm])
    with atomic_path(path) as tmp:
        np.savetxt(tmp, table, fmt="%.10g", delimiter=",", header=",".join(header), comments="")
