"""Write a run's results into a directory: HDF5, CSV and the figures.

``DIR/results.h5``    time series of every trial, lead-in and lead-out (see io.results)
``DIR/metrics.csv``   one row per trial: 3D and per-axis RMS and maximum error, mm
``DIR/tracking.png``  reference and true end effector per axis over the whole run
``DIR/error.png``     end-effector error per axis and 3D, unscored stretches shaded
``DIR/pneumatics.png`` measured chamber pressures and valve inputs, last two trials
``DIR/convergence.png`` RMS and max error per trial, log scale (with more than one trial)

The folder is one unit: it is written into a temporary sibling folder and put in place
only when complete (:func:`tumourmimic.io.atomic.atomic_directory`); an existing folder is
refused unless ``force``, which replaces it as a whole. A run a detected fault ended is
written the same way:
the complete trials as usual, the interrupted piece as one more group (attributes
``piece``, ``trial``, ``complete = False``, ``tripped_at_s``) holding what was recorded up
to the end of the safe-state hold, and the fault report in ``summary.json`` (and the
``summary_json`` attribute of the HDF5 file) under ``"fault"``. A run stopped by the
operator (an e-stop from the run's chunk hook, e.g. on SIGINT) likewise, plus
``DIR/INTERRUPTED.txt`` (one line: what stopped it, when) and ``"complete": false``,
``"stopped"`` in the summary (the HDF5 root attributes ``complete`` and ``stopped``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tumourmimic.experiment.runner import SERIES_UNITS, RunResult
from tumourmimic.io.atomic import atomic_directory, write_text_atomic
from tumourmimic.io.results import write_metrics_csv, write_results_h5
from tumourmimic.report import plots


def _pieces(result: RunResult) -> list[dict[str, np.ndarray]]:
    # every recorded piece in time order, the interrupted one last
    pieces = []
    if result.unscored and result.unscored[0]["t"][0] == 0.0:
        pieces.append(result.unscored[0])
    pieces.extend(t.series for t in result.trials if t.series is not None)
    pieces.extend(p for p in result.unscored if p["t"][0] != 0.0)
    if result.interrupted is not None and "series" in result.interrupted:
        pieces.append(result.interrupted["series"])
    return pieces


def _timeline(result: RunResult) -> dict[str, np.ndarray]:
    pieces = _pieces(result)
    return {k: np.concatenate([p[k] for p in pieces]) for k in ("t", "r_ref", "r_true",
                                                               "scored", "p_meas", "u")}


def interrupted_note(result: RunResult) -> str | None:
    """One line saying what stopped ``result`` early (None for a run that was not stopped)."""
    stop = result.stop
    if stop is None or result.complete:
        return None
    during = f"trial {stop['trial']}" if stop["trial"] else stop["piece"]
    by = f" by {stop['reason']}" if stop.get("reason") else ""
    if stop["action"] == "estop":
        what = f"the safe state ({stop.get('safe_state')}) from t = {stop['t_s']:g} s on"
    else:
        what = (f"a clean stop requested at t = {stop['t_s']:g} s, the rig brought back "
                "to rest")
    return (f"INTERRUPTED{by} during {during}: {what}; {len(result.trials)} of "
            f"{result.settings.trials} trials complete (summary.json: complete = false)")


def write_run_outputs(result: RunResult, out_dir: str | Path, *,
                      force: bool = False) -> list[Path]:
    """Write the results files and figures of ``result`` as the folder ``out_dir``.

    The folder appears complete or not at all; an existing ``out_dir`` is refused unless
    ``force`` (then replaced as a whole).

    Returns
    -------
    list of Path
        The files written (their final names).
    """
    final = Path(out_dir)
    with atomic_directory(final, force=force) as tmp:
        written = _write_run_files(result, tmp)
    return [final / p.name for p in written]


def _write_run_files(result: RunResult, out: Path) -> list[Path]:
    summary = result.summary()
    written: list[Path] = []
    meta = {
        "controller": result.settings.controller,
        "ilc": result.settings.ilc,
        "motion": result.schedule.motion.description,
        "rig": result.nominal.name,
        "true_rig": result.true_rig.name,
        "seed": result.settings.seed,
        "settle_time_s": result.schedule.lead_s,
        "rate_hz": result.schedule.rate_hz,
        "scoring": result.schedule.describe(),
        "summary_json": json.dumps(summary),
        "complete": result.complete,
        "stopped": json.dumps(result.stop),
    }
    if result.settings.record and all(t.series is not None for t in result.trials):
        trials = [t.series for t in result.trials]
        attrs = []
        for t in result.trials:
            m = t.metrics
            a: dict[str, object] = {"rms_mm": m.rms_mm, "max_mm": m.max_mm}
            for axis in ("LR", "AP", "CC"):
                a[f"rms_{axis}_mm"] = m.rms_axis_mm[axis]
                a[f"max_{axis}_mm"] = m.max_axis_mm[axis]
            attrs.append(a)
        names = [("lead_in" if p["t"][0] == 0.0 else "lead_out") for p in result.unscored]
        extra = [dict(s) for s in result.unscored]
        extra_attrs: list[dict[str, object]] = [{"piece": nm} for nm in names]
        cut = result.interrupted
        if cut is not None and "series" in cut:
            extra.append(dict(cut["series"]))
            extra_attrs.append({"piece": cut["piece"].replace("-", "_"),
                                "trial": cut["trial"] or 0, "complete": False,
                                "tripped_at_s": (result.trip or result.stop or {}).get(
                                    "t_s", -1.0),
                                "cause": ("fault" if result.trip is not None
                                          else "operator-stop")})
        h5 = out / "results.h5"
        write_results_h5(h5, meta, [*trials, *extra],
                         [*attrs, *extra_attrs], SERIES_UNITS,
                         events=[*result.events, *result.guard_events,
                                 *([{"fault": result.fault_summary()}]
                                   if result.fault_summary() else [])])
        written.append(h5)
    rows = [{"trial": t.trial, **t.metrics.as_dict()} for t in result.trials]
    csv_path = out / "metrics.csv"
    write_metrics_csv(csv_path, rows)
    written.append(csv_path)
    summary_path = out / "summary.json"
    write_text_atomic(summary_path, json.dumps(summary, indent=2) + "\n")
    written.append(summary_path)

    if _pieces(result) and (not result.trials or result.trials[0].series is not None):
        tl = _timeline(result)
        title = (f"{result.settings.controller} controller, ILC {result.settings.ilc}: "
                 f"{result.schedule.motion.description}")
        plots.plot_tracking(out / "tracking.png", tl["t"], tl["r_ref"], tl["r_true"], title)
        plots.plot_error(out / "error.png", tl["t"], tl["r_ref"], tl["r_true"],
                         ~tl["scored"].astype(bool), title)
        last = _pieces(result)[-2:]
        t_p = np.concatenate([s["t"] for s in last])
        plots.plot_pneumatics(out / "pneumatics.png", t_p,
                              np.concatenate([s["p_meas"] for s in last]),
                              np.concatenate([s["u"] for s in last]),
                              result.nominal.pneumatics.ambient_pressure_pa,
                              f"{result.settings.controller}: last trials")
        written += [out / "tracking.png", out / "error.png", out / "pneumatics.png"]
    if len(result.trials) > 1:
        plots.plot_convergence(out / "convergence.png",
                               [t.metrics.rms_mm for t in result.trials],
                               [t.metrics.max_mm for t in result.trials],
                               f"learning curve: {result.settings.controller}, "
                               f"ILC {result.settings.ilc}")
        written.append(out / "convergence.png")
    note = interrupted_note(result)
    if note is not None:
        write_text_atomic(out / "INTERRUPTED.txt", note + "\n")
        written.append(out / "INTERRUPTED.txt")
    return written
