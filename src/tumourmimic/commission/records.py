"""The commissioning folder: records in HDF5, a JSON report, and (twin only) the truth.

``COMMISSION_DIR/commission.h5``
    one group per experiment record (``u`` (N, 6), ``sensors`` (N + 1, 9) in the port
    layout, attributes: kind and the record's settings), file attributes: the nominal rig
    as TOML text, the sample time, the status (``complete`` or ``stopped``) and the
    message that stopped it;
``COMMISSION_DIR/report.json``
    status, message, the records taken, plant, seed and timings;
``COMMISSION_DIR/truth.toml`` (digital twin only)
    the twin's true rig and its sensor offsets. EVALUATION ONLY: calibration never reads
    it for the fit; ``calibrate`` reads it only to report the errors against it.
"""

from __future__ import annotations

import datetime as _dt
import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from tumourmimic import __version__
from tumourmimic.commission.experiments import Record
from tumourmimic.commission.rig_toml import rig_document, rig_to_toml
from tumourmimic.errors import ResultsFileError
from tumourmimic.io.atomic import atomic_path, write_text_atomic
from tumourmimic.rig.params import RigParams, parse_rig_toml

RECORDS_FILE = "commission.h5"
REPORT_FILE = "report.json"
TRUTH_FILE = "truth.toml"
TRUTH_HEADER = (
    "EVALUATION ONLY - the digital twin's hidden true rig of this commissioning run.\n"
    "Calibration never uses it for the fit; 'tumourmimic calibrate' reads it only to\n"
    "report errors_vs_truth. A real rig has no such file.")


def _attr(value: Any) -> Any:
    if isinstance(value, str | int | float | bool | np.integer | np.floating):
        return value
    return json.dumps(value, default=str)


def write_records(path: str | Path, records: list[Record], nominal_toml: str, dt_s: float,
                  status: str, message: str, info: dict[str, Any]) -> None:
    """Write every record into one HDF5 file, atomically."""
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["tumourmimic_version"] = __version__
            f.attrs["created_utc"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
            f.attrs["nominal_rig_toml"] = nominal_toml
            f.attrs["dt_s"] = dt_s
            f.attrs["status"] = status
            f.attrs["message"] = message
            for key, value in info.items():
                f.attrs[key] = _attr(value)
            for k, rec in enumerate(records):
                g = f.create_group(f"{k:03d}_{rec.name}")
                g.attrs["name"] = rec.name
                g.attrs["kind"] = rec.kind
                g.attrs["meta"] = json.dumps(rec.meta, default=float)
                for name, arr, unit in (("u", rec.u, "1"),
                                        ("sensors", rec.sensors, "rad, rad, m, Pa x6")):
                    ds = g.create_dataset(name, data=arr, compression="gzip",
                                          compression_opts=4, shuffle=True)
                    ds.attrs["unit"] = unit


@dataclass
class CommissionData:
    """What :func:`read_commission` returns."""

    records: list[Record]
    nominal: RigParams
    dt_s: float
    status: str
    message: str


def read_commission(directory: str | Path) -> CommissionData:
    """Read ``commission.h5`` of a commissioning folder."""
    path = Path(directory) / RECORDS_FILE
    if not path.is_file():
        raise ResultsFileError(f"no {RECORDS_FILE} here (not a commissioning folder; make "
                               "one with 'tumourmimic commission --out DIR')",
                               source=str(directory))
    try:
        with h5py.File(path, "r") as f:
            nominal = parse_rig_toml(str(f.attrs["nominal_rig_toml"]), f"{path}: nominal rig")
            dt = float(f.attrs["dt_s"])
            status, message = str(f.attrs["status"]), str(f.attrs["message"])
            records = []
            for key in sorted(f.keys()):
                g = f[key]
                records.append(Record(str(g.attrs["name"]), str(g.attrs["kind"]),
                                      np.asarray(g["u"]), np.asarray(g["sensors"]),
                                      json.loads(str(g.attrs["meta"]))))
    except (OSError, KeyError) as err:
        raise ResultsFileError(f"cannot read the records: {err}", source=str(path)) from None
    return CommissionData(records, nominal, dt, status, message)


def write_truth(directory: str | Path, true_rig: RigParams, sensor_offsets: np.ndarray,
                cylinder_offsets_m: np.ndarray) -> None:
    """``truth.toml``: the true rig (a loadable rig file) and, in ``[evaluation_only]``,
    the sensor offsets; the header says it is for evaluation only."""
    doc = rig_document(true_rig)
    doc["evaluation_only"] = {
        "note": "the twin's hidden truth, for errors_vs_truth only",
        "encoder_offset_rad": [float(sensor_offsets[0]), float(sensor_offsets[1])],
        "position_sensor_offset_um": float(sensor_offsets[2]) * 1e6,
        "zero_offset_um": [float(v) * 1e6 for v in cylinder_offsets_m],
    }
    import tomli_w

    text = "".join(f"# {h}\n" for h in TRUTH_HEADER.splitlines()) + "\n" + tomli_w.dumps(doc)
    write_text_atomic(Path(directory) / TRUTH_FILE, text)


def read_truth(directory: str | Path) -> tuple[RigParams, np.ndarray] | None:
    """The true rig and the zero offsets (m, cylinder positions at the A stops), or None."""
    path = Path(directory) / TRUTH_FILE
    if not path.is_file():
        return None
    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    ev = doc.pop("evaluation_only", {})
    import tomli_w

    rig = parse_rig_toml(tomli_w.dumps(doc), str(path))
    offsets = np.asarray(ev.get("zero_offset_um", [0.0, 0.0, 0.0]), dtype=float) * 1e-6
    return rig, offsets


def write_report(directory: str | Path, report: dict[str, Any]) -> None:
    """``report.json`` (atomic)."""
    write_text_atomic(Path(directory) / REPORT_FILE, json.dumps(report, indent=2) + "\n")


__all__ = [
    "RECORDS_FILE",
    "REPORT_FILE",
    "TRUTH_FILE",
    "CommissionData",
    "read_commission",
    "read_truth",
    "rig_to_toml",
    "write_records",
    "write_report",
    "write_truth",
]
