"""Results files of a run: HDF5 time series per trial and a CSV of per-trial metrics.

HDF5 layout (every dataset carries a ``unit`` attribute and a ``description``)::

    /                 attrs: tumourmimic_version, controller, ilc, motion, rig, seed,
                             settle_time_s, rate_hz, created_utc, status
    /trial_001/       attrs: rms_mm, max_mm, rms_<axis>_mm, max_<axis>_mm
        t                       (N,)    s
        r_ref, r_true, r_meas   (N, 3)  m    end effector (LR, AP, CC)
        ...                     whatever the run recorded, with units
    /events           attrs: one entry per ILC guard action or fault detection

Both files are written atomically (see :mod:`tumourmimic.io.atomic`).
"""

from __future__ import annotations

import csv
import datetime as _dt
import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from tumourmimic import __version__
from tumourmimic.io.atomic import atomic_path, write_text_atomic


def _attr(value: Any) -> Any:
    if isinstance(value, str | int | float | bool | np.integer | np.floating):
        return value
    return json.dumps(value, default=str)


def write_results_h5(
    path: str | Path,
    meta: Mapping[str, Any],
    trials: Sequence[Mapping[str, np.ndarray]],
    trial_attrs: Sequence[Mapping[str, Any]],
    units: Mapping[str, tuple[str, str]],
    events: Sequence[Mapping[str, Any]] = (),
) -> None:
    """Write all trials of a run into one HDF5 file, atomically.

    Parameters
    ----------
    path : path of the ``.h5`` file
    meta : run-level attributes (strings, numbers, or JSON-serialisable values)
    trials : one mapping ``name -> array`` per trial
    trial_attrs : one mapping of attributes (the metrics) per trial
    units : ``name -> (unit, description)`` for every dataset name used in ``trials``
    events : guard actions, fault detections ... each a JSON-serialisable mapping
    """
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["tumourmimic_version"] = __version__
            f.attrs["created_utc"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
            for key, value in meta.items():
                f.attrs[key] = _attr(value)
            for j, (data, attrs) in enumerate(zip(trials, trial_attrs, strict=True), start=1):
                g = f.create_group(f"trial_{j:03d}")
                for key, value in attrs.items():
                    g.attrs[key] = _attr(value)
                for name, arr in data.items():
                    ds = g.create_dataset(name, data=np.asarray(arr), compression="gzip",
                                          compression_opts=4, shuffle=True)
                    unit, description = units.get(name, ("", ""))
                    ds.attrs["unit"] = unit
                    ds.attrs["description"] = description
            ev = f.create_group("events")
            for k, event in enumerate(events):
                ev.attrs[f"event_{k:03d}"] = json.dumps(event, default=str)


def write_metrics_csv(path: str | Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Write per-trial metrics as CSV (one row per trial, flat columns), atomically."""
    flat_rows = []
    for row in rows:
        flat: dict[str, Any] = {}
        for key, value in row.items():
            if isinstance(value, Mapping):
                for sub, v in value.items():
                    flat[f"{key.removesuffix('_mm')}_{sub}_mm" if key.endswith("_mm")
                         else f"{key}_{sub}"] = v
            else:
                flat[key] = value
        flat_rows.append(flat)
    fields: list[str] = []
    for row in flat_rows:
        fields.extend(k for k in row if k not in fields)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for row in flat_rows:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    write_text_atomic(path, buf.getvalue())
