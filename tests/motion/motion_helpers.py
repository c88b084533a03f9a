"""Helpers shared by the motion tests (a plain module: conftest is not importable)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tumourmimic.motion.traces import MIN_SAMPLES
from tumourmimic.motion.trajectory import Motion


def fd_mismatch(motion: Motion, t: np.ndarray, h: float = 1e-6) -> list[float]:
    """Largest |central difference of flag[j] - flag[j+1]|, relative to max |flag[j+1]|.

    Returns one number per j = 0, 1, 2 (velocity, acceleration, jerk checked).
    """
    f = motion.flag_at(t)
    fp = motion.flag_at(t + h)
    fm = motion.flag_at(t - h)
    out = []
    for j in range(3):
        fd = (fp[j] - fm[j]) / (2.0 * h)
        scale = max(float(np.max(np.abs(f[j + 1]))), 1e-9)
        out.append(float(np.max(np.abs(fd - f[j + 1]))) / scale)
    return out


def good_rows(n: int = 20, rate: float = 5.0, sep: str = ",", cols: int = 4) -> list[str]:
    t = np.arange(n) / rate
    cc = 6.0 * np.sin(2 * np.pi * t / 4.0)
    rows = []
    for ti, c in zip(t, cc, strict=True):
        values = [ti, 0.3 * c, 0.5 * c, c, 1.0, 2.0, 3.0][:cols]
        rows.append(sep.join(f"{v:.6f}" for v in values))
    return rows


def write(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def vxp(rows: list[str], scale_factor: str = "10") -> list[str]:
    return [
        "[Header]",
        "CRC=12345",
        "Version=1.6",
        "Data_layout=amplitude,phase,timestamp,validflag,ttlin,mark,ttlout",
        "Patient_ID=Anonymous",
        "Date=01-01-2000",
        "Total_study_time=10",
        "Samples_per_second=30",
        f"Scale_factor={scale_factor}",
        "[Data]",
        *rows,
    ]


def vxp_rows(n: int = 300) -> list[str]:
    rows = []
    for i in range(n):
        t_ms = 111424 + round(i * 1000 / 30)
        amp = 0.5 * np.sin(2 * np.pi * i / 30 / 4.0)  # 1 cm peak-to-peak, 4 s period
        valid = -1 if i in (40, 41) else 0
        mark = "Z" if i % 120 == 0 else ""
        rows.append(f"{amp:.4f},{3.14:.4f},{t_ms},{valid},1,{mark},0")
    return rows


HEADER = "t,x,y,z"
ROWS = good_rows(20)


def replace_row(rows: list[str], index: int, text: str) -> list[str]:
    out = list(rows)
    out[index] = text
    return out


def scaled(rows: list[str], factor: float) -> list[str]:
    out = []
    for r in rows:
        t, *xyz = r.split(",")
        out.append(",".join([t, *(f"{float(v) * factor:.8f}" for v in xyz)]))
    return out


#: (file name, lines, expected line or None, fragment of the message)
BAD_FILES = [
    ("no_numbers.csv", [HEADER, "a,b,c,d", *ROWS], 2, "not a number"),
    ("words.txt", ["this is not a trace file at all"], 1, "not a number"),
    ("header_only.csv", [HEADER], 1, "no numbers"),
    ("blank.csv", [""], None, "empty"),
    ("ragged.csv", [HEADER, *replace_row(ROWS, 4, "1.0,2.0,3.0")], 6, "ragged row"),
    (
        "ragged.txt",
        [r.replace(",", " ") for r in replace_row(good_rows(cols=7), 7, "1.4,1,2,3,4,5")],
        8,
        "ragged row",
    ),
    ("backwards.csv", [HEADER, *replace_row(ROWS, 6, "1.0,0,0,0")], 8, "does not increase"),
    ("nan.csv", [HEADER, *replace_row(ROWS, 3, "0.6,nan,0,0")], 5, "finite number"),
    (
        "inf.txt",
        [*replace_row([r.replace(",", " ") for r in good_rows(cols=7)], 2, "0.4 1 inf 0 0 0 0")],
        3,
        "finite number",
    ),
    ("empty_field.csv", [HEADER, *replace_row(ROWS, 0, "0.0,,0,0")], 2, "is empty"),
    (
        "short.csv",
        [HEADER, *ROWS[:4]],
        5,
        f"only 4 samples; a trace needs at least {MIN_SAMPLES}",
    ),
    ("metres.csv", [HEADER, *scaled(ROWS, 0.001)], 7, "look like metres"),
    ("cm.csv", [HEADER, *scaled(ROWS, 0.05)], 7, "look like cm"),
    ("cm_header.csv", ["t [s],x [cm],y [cm],z [cm]", *ROWS], 1, "is in cm"),
    ("micrometres.csv", [HEADER, *scaled(ROWS, 1000.0)], 7, "not mm"),
    (
        "ms.csv",
        [
            HEADER,
            *[",".join([str(float(r.split(",")[0]) * 1000), *r.split(",")[1:]]) for r in ROWS],
        ],
        3,
        "looks like ms",
    ),
    ("no_header.csv", ROWS, 1, "no header row"),
    ("no_time.csv", ["a,x,y,z", *ROWS], 1, "no time column"),
    ("trace.dat", ROWS, None, "unknown extension '.dat'"),
    ("noheader.vxp", vxp_rows(20), 1, "must start with [Header]"),
    ("nodata.vxp", vxp([])[:-1], None, "no [Data] section"),
    ("ragged.vxp", vxp(replace_row(vxp_rows(20), 5, "0.1,3.1,111600")), 16, "ragged row"),
]
