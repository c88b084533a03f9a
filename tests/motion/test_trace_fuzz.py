"""Fuzzing the trace reader: any file gives a parsed trace or a TraceFormatError, nothing else.

(One documented exception: a delimited file whose column names match no default axis map
is refused with the MotionParameterError of the axis map, ``source="axes"``.)

The files are drawn by hypothesis: raw bytes, random text, and CSV/TSV, IntERAct and
Varian RPM-like files built from realistic pieces (headers with and without units,
increasing times, positions in mm) and then damaged (NaN and infinite values, words,
empty fields, ragged rows, repeated or falling times, huge or negative times, huge
positions, missing sections, a byte-order mark), under random extensions. A trace that
parses must be usable: strictly increasing finite times from 0, finite positions and a
finite flag.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from tumourmimic.errors import MotionParameterError, TraceFormatError
from tumourmimic.motion.traces import MIN_SAMPLES, Trace, load_trace

EXTENSIONS = (".csv", ".tsv", ".txt", ".vxp", ".CSV", ".Vxp", ".dat", ".csv.gz", "", ".")

_counter = itertools.count()

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e3, max_value=1e3),
    st.integers(min_value=-10**20, max_value=10**20),
)
tokens = st.one_of(
    numbers.map(repr),
    st.sampled_from(["", " ", "nan", "NaN", "inf", "-inf", "1e999", "-0", "1,5", "0x10",
                     "1_000", "--1", "abc", "1e", "\x00", "٣", "½", "１２"]),
    st.text(max_size=6),
)
column_names = st.sampled_from([
    "t", "time", "timestamp", "t [s]", "t [ms]", "time_s", "time (min)", "x", "y", "z",
    "x [mm]", "y [cm]", "z (m)", "z_um", "LR", "AP", "CC", "SI", "LR_mm", "CC [deg]",
    "amplitude", "rx", "", "t", "x",
]) | st.text(max_size=8)


@st.composite
def clean_columns(draw, n_pos: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Plausible samples: increasing times (s) and breathing-like positions (mm)."""
    if draw(st.integers(0, 3)):  # mostly plausible, so that many files parse
        n = draw(st.integers(min_value=10, max_value=80))
        dt = draw(st.sampled_from([0.2, 0.04, 0.5]))
        t0 = draw(st.sampled_from([0.0, 12.5, -30.0]))
        amp = draw(st.sampled_from([10.0, 2.0, 25.0]))
    else:  # sometimes absurd
        n = draw(st.integers(min_value=0, max_value=80))
        dt = draw(st.sampled_from([1e-9, 3.0, 250.0, 0.2]))
        t0 = draw(st.sampled_from([1e12, -1e15, 1e300, 0.0]))
        amp = draw(st.sampled_from([0.01, 500.0, 1e-300, 1e300]))
    t = t0 + dt * np.arange(n)
    phase = np.linspace(0, 4 * np.pi, max(n, 1))[:n]
    pos = np.zeros((n, n_pos))
    for k in range(n_pos):
        pos[:, k] = amp * np.sin(phase + k)
    return t, pos


@st.composite
def damaged_rows(draw, rows: list[list[str]]) -> list[list[str]]:
    """Apply a few random kinds of damage to text rows."""
    rows = [list(r) for r in rows]
    for _ in range(draw(st.sampled_from([0, 0, 0, 1, 2, 3]))):
        if not rows:
            break
        i = draw(st.integers(min_value=0, max_value=len(rows) - 1))
        kind = draw(st.sampled_from(["token", "drop", "extra", "dup", "swap", "blank"]))
        if kind == "token" and rows[i]:
            j = draw(st.integers(min_value=0, max_value=len(rows[i]) - 1))
            rows[i][j] = draw(tokens)
        elif kind == "drop" and rows[i]:
            rows[i].pop()
        elif kind == "extra":
            rows[i].append(draw(tokens))
        elif kind == "dup":
            rows.insert(i, list(rows[i]))
        elif kind == "swap" and i + 1 < len(rows):
            rows[i], rows[i + 1] = rows[i + 1], rows[i]
        elif kind == "blank":
            rows[i] = []
    return rows


@st.composite
def delimited_file(draw, sep: str) -> str:
    if draw(st.integers(0, 5)) == 0:
        sep = draw(st.sampled_from([",", "\t", ";", " "]))
    header = []
    if draw(st.integers(0, 4)):
        first = draw(st.sampled_from([["t [s]", "x [mm]", "y [mm]", "z [mm]"],
                                      ["time_s", "LR_mm", "AP_mm", "CC_mm"],
                                      ["t", "SI"], ["t [ms]", "x", "y", "z"]]))
        keep = len(first) if draw(st.integers(0, 4)) else draw(st.integers(1, len(first)))
        header = first[:keep]
    if not header or draw(st.integers(0, 3)) == 0:
        header += draw(st.lists(column_names, min_size=0, max_size=4))
    t, pos = draw(clean_columns(n_pos=max(len(header) - 1, 0)))
    rows = [[repr(float(v)) for v in (ti, *p)] for ti, p in zip(t, pos, strict=True)]
    rows = draw(damaged_rows(rows))
    lines = [sep.join(header)] if header or draw(st.booleans()) else []
    if draw(st.booleans()):
        lines.insert(0, "# " + draw(st.text(max_size=20)).replace("\n", " "))
    lines += [sep.join(r) for r in rows]
    return "\n".join(lines)


@st.composite
def interact_file(draw) -> str:
    t, pos = draw(clean_columns(n_pos=6))
    rows = [[f"{v:.6g}" for v in (ti, *p)] for ti, p in zip(t, pos, strict=True)]
    rows = draw(damaged_rows(rows))
    sep = draw(st.sampled_from([" ", "\t", "   ", ","]))
    return "\n".join(sep.join(r) for r in rows)


@st.composite
def vxp_file(draw) -> str:
    lines = []
    if draw(st.integers(0, 9)):
        lines.append("[Header]" if draw(st.integers(0, 4)) else
                     draw(st.sampled_from(["[header]", " [Header] ", "[Data]", "Header"])))
    header_items = draw(st.lists(st.sampled_from([
        "CRC=1234", "Version=1.6", "Data_layout=amplitude,phase,timestamp,validflag,ttlin,"
        "mark,ttlout", "Data_layout=phase,amplitude", "Patient_ID=X", "Scale_factor=10",
        "Scale_factor=0", "Scale_factor=-2", "Scale_factor=nan", "Scale_factor=inf",
        "Scale_factor=abc", "Scale_factor=", "no equals sign", "Date=2024-01-01",
    ]), max_size=5))
    lines += header_items
    if draw(st.integers(0, 9)):
        lines.append("[Data]")
    t, pos = draw(clean_columns(n_pos=1))
    rows = []
    for k, (ti, p) in enumerate(zip(t, pos, strict=True)):
        valid = draw(st.sampled_from(["0", "0", "0", "-1", "1"])) if k % 7 == 3 else "0"
        rows.append([f"{p[0]:.5g}", "0.5", f"{ti * 1000:.6g}", valid, "0", "0", "0"][
            : draw(st.sampled_from([7, 7, 7, 6]))])
    rows = draw(damaged_rows(rows))
    lines += [",".join(r) for r in rows]
    return "\n".join(lines)


@st.composite
def trace_files(draw) -> tuple[bytes, str]:
    """``(content, extension)``: mostly a format-like file under its own extension."""
    kind = draw(st.sampled_from(["bytes", "text", "csv", "tsv", "interact", "vxp"]))
    if kind == "bytes":
        return draw(st.binary(max_size=600)), draw(st.sampled_from(EXTENSIONS))
    if kind == "text":
        return draw(st.text(max_size=600)).encode("utf-8"), draw(st.sampled_from(EXTENSIONS))
    text = draw({"csv": delimited_file(","), "tsv": delimited_file("\t"),
                 "interact": interact_file(), "vxp": vxp_file()}[kind])
    if draw(st.integers(0, 4)) == 0:
        text = text.replace("\n", draw(st.sampled_from(["\r\n", "\r", "\n\n"])))
    data = (b"\xef\xbb\xbf" if draw(st.integers(0, 4)) == 0 else b"") + text.encode("utf-8")
    own = {"csv": ".csv", "tsv": ".tsv", "interact": ".txt", "vxp": ".vxp"}[kind]
    suffix = draw(st.sampled_from(EXTENSIONS)) if draw(st.integers(0, 6)) == 0 else own
    return data, suffix



def _check_parsed(trace: Trace) -> None:
    t, pos = trace.t_s, trace.position_mm
    assert t.size >= MIN_SAMPLES and pos.shape == (t.size, 3)
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    assert np.all(np.isfinite(t)) and np.all(np.isfinite(pos))
    flag = trace.flag_at(np.linspace(0.0, float(t[-1]), 7))
    assert flag.shape == (4, 7, 3) and np.all(np.isfinite(flag))


def _rows(pattern: str, n: int = 12) -> bytes:
    """``n`` lines of ``pattern`` with a time ``t`` (s), ``ms``, ``big`` and a position ``x``."""
    return "\n".join(pattern.format(t=0.2 * k, ms=200 * k, big=1e300 + k * 1e290,
                                     x=10 * math.sin(k)) for k in range(n)).encode()


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("trace_fuzz")


@settings(max_examples=200, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(case=trace_files())
@example(case=(b"", ".csv"))
@example(case=(b"", ".txt"))
@example(case=(b"", ".vxp"))
@example(case=(b"t,x,y,z\n", ".csv"))
@example(case=(b"\xef\xbb\xbf\n\n# only a comment\n", ".tsv"))
@example(case=(_rows("{t},nan,1,2"), ".csv"))
@example(case=(b"t,x,y,z\n" + _rows("{t},{x},1,2"), ".csv"))
@example(case=(b"t [s],x [mm],y [mm],z [mm]\n" + _rows("{big},{x},1,2"), ".csv"))
@example(case=(b"t\tSI\n" + _rows("{t}\t{x}"), ".tsv"))
@example(case=(_rows("{t} {x} 1 2 0 0 0"), ".txt"))
@example(case=(b"[Header]\nScale_factor=10\n[Data]\n" + _rows("{x},0,{ms},0,0,0,0"), ".vxp"))
def test_reader_gives_a_trace_or_a_trace_format_error(fuzz_dir: Path,
                                                      case: tuple[bytes, str]) -> None:
    data, suffix = case
    path = fuzz_dir / f"case{next(_counter)}{suffix}"
    path.write_bytes(data)
    try:
        trace = load_trace(path)
    except MotionParameterError as err:
        # The one refusal that is not a TraceFormatError: columns that match no default
        # axis map (say "t,a,b") are read fine, and the remedy is the axis map option.
        assert err.source == "axes" and "do not say which is LR, AP, CC" in err.message, err
        event("MotionParameterError: no default axis map")
        return
    except TraceFormatError as err:
        assert str(err).strip() and "\n" not in str(err)
        event(f"TraceFormatError: {err.message[:30]}")
        return
    event("parsed")
    _check_parsed(trace)
