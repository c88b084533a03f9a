"""Commissioning and calibration as the CLI runs them: folders in, folders and files out."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tumourmimic.commission import records as rec_io
from tumourmimic.commission.calibrate import calibrate, compare_with_truth
from tumourmimic.commission.experiments import (
    CommissioningError,
    CommissionSettings,
    run_commissioning,
)
from tumourmimic.commission.rig_toml import rig_to_toml
from tumourmimic.commission.twin_plant import commission_twin, cylinder_offsets
from tumourmimic.errors import RigParameterError
from tumourmimic.io.atomic import write_text_atomic
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch
from tumourmimic.rig.params import RigParams, parse_rig_toml


def commission_on_twin(out_dir: str | Path, nominal: RigParams, *, seed: int = 0,
                       mismatch: ParameterMismatch | None = None, sensor_noise: bool = True,
                       broken: str | None = None, settings: CommissionSettings | None = None,
                       progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Commission the seed's twin (true rig as in ``run --seed``); write the folder.

    Returns the report (also written as ``report.json``). On a stop the folder still gets
    every record taken, the report says ``"status": "stopped"`` and why, and the
    :class:`~tumourmimic.commission.experiments.CommissioningError` is raised again.
    """
    out = Path(out_dir)
    mismatch = ParameterMismatch() if mismatch is None else mismatch
    settings = settings or CommissionSettings()
    true_rig = apply_mismatch(nominal, mismatch, seed)
    plant, offsets = commission_twin(true_rig, seed=seed, sensor_noise=sensor_noise,
                                     broken=broken)
    t0 = time.perf_counter()
    status, message, error = "complete", "", None
    try:
        records = run_commissioning(plant, nominal, settings, progress=progress)
    except CommissioningError as err:
        records, status, message, error = err.records, "stopped", str(err), err
    wall = time.perf_counter() - t0
    info = {"plant": f"digital twin: {true_rig.name}", "seed": seed,
            "sensor_noise": sensor_noise, "broken": broken or "",
            "mismatch": {k: list(getattr(mismatch, k)) for k in (
                "mass", "friction", "conductance", "dead_volume", "supply_pressure",
                "sensor_noise")}}
    rec_io.write_records(out / rec_io.RECORDS_FILE, records, rig_to_toml(nominal),
                         settings.dt_s, status, message, info)
    rec_io.write_truth(out, true_rig, offsets, cylinder_offsets(true_rig, offsets))
    report = {"status": status, "message": message, "records": [r.name for r in records],
              "experiments_done": sorted({r.kind for r in records}),
              "simulated_s": round(float(plant.twin.time_s), 3), "wall_s": round(wall, 2),
              **info}
    rec_io.write_report(out, report)
    if error is not None:
        raise error
    return report


#: Why the controller's rig keeps the nominal masses (the header of ``*_controller.toml``).
CONTROLLER_RIG_NOTE = (
    "For 'run --nominal-rig': the calibrated rig with the reduced masses of the nominal\n"
    "rig the controller settings were tuned on. The cascaded position law is\n"
    "F = m (a_ref - k1 e' - k0 e - ki int e) + F_U: the mass multiplies the tuned loop\n"
    "gains, so a lighter calibrated mass softens the tuned loop (measured on the twin of\n"
    "seed 101 at twice the mismatch, true masses 0.49-0.68 x nominal, shipped accuracy\n"
    "profile: 0.162 mm RMS with the nominal rig, 0.290 mm with only the true masses,\n"
    "0.162 mm with every other true parameter). Use the masses of rig.toml after\n"
    "re-tuning the controller.")


def controller_rig(calibrated: RigParams, nominal: RigParams) -> RigParams:
    """The calibrated rig for the controller's nominal model: every fitted parameter except
    the cylinders' reduced masses, which stay the nominal rig's (:data:`CONTROLLER_RIG_NOTE`)."""
    from dataclasses import replace

    cyl = tuple(replace(c, reduced_mass_kg=n.reduced_mass_kg)
                for c, n in zip(calibrated.cylinders, nominal.cylinders, strict=True))
    return replace(calibrated, cylinders=cyl)  # type: ignore[arg-type]


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def calibrate_dir(directory: str | Path, out_path: str | Path) -> dict[str, Any]:
    """Fit the records of a commissioning folder; write the rig TOML, its report, a figure."""
    data = rec_io.read_commission(directory)
    t0 = time.perf_counter()
    cal = calibrate(data.records, data.nominal, data.dt_s)
    wall = time.perf_counter() - t0
    out = Path(out_path)
    header = (f"Calibrated by 'tumourmimic calibrate' from {directory}\n"
              f"({len(data.records)} records, commissioning {data.status}). Parameters\n"
              "the records did not reach keep the nominal rig's values.")
    rig_text = rig_to_toml(cal.rig, header)
    ctrl_text = rig_to_toml(controller_rig(cal.rig, data.nominal),
                            header + "\n\n" + CONTROLLER_RIG_NOTE)
    for text in (rig_text, ctrl_text):
        # what 'run --rig' would refuse is not written (the fits keep to the physical
        # ranges; this is the last check, against the rig parser itself)
        try:
            parse_rig_toml(text, str(out))
        except RigParameterError as err:
            raise CommissioningError(f"the fit gave a rig that the rig parser refuses "
                                     f"({err}); nothing written",
                                     source=str(directory)) from None
    write_text_atomic(out, rig_text)
    ctrl_path = out.with_name(out.stem + "_controller.toml")
    write_text_atomic(ctrl_path, ctrl_text)
    params = {k: {"value": _finite(v.value), "ci95": _finite(v.ci95), "unit": v.unit,
                  "from": v.source} for k, v in cal.parameters.items()}
    summary: dict[str, Any] = {
        "out": str(out), "controller_rig": str(ctrl_path), "commission_dir": str(directory),
        "commissioning_status": data.status, "records": len(data.records),
        "wall_s": round(wall, 2), "parameters": params,
        "residuals": {k: _finite(v) for k, v in cal.residuals.items()},
        "not_identified": {
            "lugre_sigma0_n_m": "pre-sliding deflection F_S/sigma0 (~50 um) is below the "
                                "encoder resolution of cylinders 1, 2 (~19 um travel)",
            "lugre_sigma1_n_s_m": "kept nominal (no experiment excites the bristle damping)",
            "stribeck_velocity_m_s": "kept nominal: the modulated slides and steps that "
                                     "fit the mass slide at several v_s and the breakaway "
                                     "ramp is slow, so mass and F_S do not depend on it; "
                                     "the slower steps (10-20 mm/s) do not identify it "
                                     "reliably",
        },
    }
    for i in range(len(cal.rig.cylinders)):
        name = f"cylinder_{i + 1}"
        if (f"{name}.coulomb_force_n" in cal.parameters
                and f"{name}.lugre_sigma2_n_s_m" not in cal.parameters):
            summary["not_identified"][f"{name}.lugre_sigma2_n_s_m"] = (
                "kept nominal: the steady sweep windows of this cylinder have about one "
                "speed, which cannot tell the viscous friction from F_C")
    truth = rec_io.read_truth(directory)
    if truth is not None:
        errors, ok, all_ok = compare_with_truth(cal, truth[0], truth[1])
        summary["errors_vs_truth"] = {k: _finite(v) for k, v in errors.items()}
        summary["within_tolerance"] = all_ok
        summary["within_tolerance_each"] = ok
        summary["truth_note"] = ("errors against truth.toml (evaluation only): relative, "
                                 "except *zero_offset_m (absolute, m)")
    write_text_atomic(out.with_name(out.stem + "_report.json"),
                      json.dumps(summary, indent=2) + "\n")
    fig_path = out.with_name(out.stem + "_fit.png")
    _figure(cal, fig_path)
    summary["figure"] = str(fig_path)
    return summary


def _figure(cal: Any, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tumourmimic.io.atomic import atomic_path

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    blk = cal.figures_data.get("blocked")
    ax = axes[0]
    if blk:
        t0 = 0.0
        for meas, sim in zip(blk["measured"], blk["simulated"], strict=True):
            t = t0 + np.arange(meas.shape[0]) * 1e-3
            ax.plot(t, meas / 1e5, color="0.6", lw=2)
            ax.plot(t, sim / 1e5, lw=0.8)
            t0 = t[-1] + 0.02
    ax.set(title="blocked pistons: charge/discharge", xlabel="record time, s",
           ylabel="pressure, bar abs (grey measured)")
    ax = axes[1]
    pts = cal.figures_data.get("sweep") or {}
    for i, p in pts.items():
        if p.shape[0]:
            ax.plot(p[:, 0] * 1e3, p[:, 1], ".", label=f"cylinder {i + 1}")
    ax.set(title="sweeps: force at constant speed", xlabel="speed, mm/s",
           ylabel="pneumatic force, N")
    if pts:
        ax.legend(fontsize=8)
    ax = axes[2]
    for key, d in (cal.figures_data.get("step") or {}).items():
        for meas, sim in zip(d["measured"], d["simulated"], strict=True):
            t = np.arange(meas.shape[0]) * 1e-3
            ax.plot(t, (meas - meas[0]) * 1e3, color="0.6", lw=2)
            ax.plot(t, (sim - meas[0]) * 1e3, lw=0.8, label=key)
    ax.set(title="pressure steps: position (grey measured)", xlabel="time, s",
           ylabel="travel, mm")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
