"""``tumourmimic twin play``: one trial of a plan on the twin, as a target runs it."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from tumourmimic.cli.error_line import EXIT_FAULT
from tumourmimic.cli.options import (
    json_option,
    mismatch_scale_option,
    no_mismatch_option,
    no_noise_option,
    seed_option,
    twin_mismatch,
    valves_option,
)
from tumourmimic.io.table_formats import FORMATS, SUFFIX

if TYPE_CHECKING:
    import numpy as np

_FLAG = ("x_d", "v_d", "a_d", "j_d")


def read_desired(path: str, plan) -> tuple[np.ndarray, int]:
    """The desired flag (4, N, 3) and trial number of a ``desired_NNN`` file of ``plan``."""
    import numpy as np

    from tumourmimic.io.recordings import RecordingError, read_columns

    cols = read_columns(path)
    got = cols.meta.get("plan_hash")
    if got is not None and got != plan.hash:
        raise RecordingError(f"variable 'plan_hash': belongs to plan {got[:12]}..., this "
                             f"plan is {plan.hash[:12]}...", source=path)
    flag = np.empty((4, plan.n_samples, 3))
    for m, name in enumerate(_FLAG):
        for i in range(3):
            var = f"{name}{i + 1}"
            if var not in cols.data:
                raise RecordingError(f"variable {var!r} is missing (not a desired "
                                     "trajectory of tumourmimic learn or plan)", source=path)
            arr = cols.data[var]
            if arr.shape != (plan.n_samples,):
                raise RecordingError(f"variable {var!r}: {arr.size} samples, the plan has "
                                     f"{plan.n_samples}", source=path)
            if not np.all(np.isfinite(arr)):
                raise RecordingError(f"variable {var!r}: not finite", source=path)
            flag[m, :, i] = arr
    trial = cols.meta.get("trial")
    if trial is None:
        match = re.search(r"desired_(\d+)", Path(path).name)
        if match is None:
            raise RecordingError("no trial number (metadata 'trial' or a name "
                                 "desired_NNN)", source=path)
        trial = match.group(1)
    return flag, int(float(trial))


@click.command("play")
@click.argument("plan_dir", metavar="PLAN_DIR")
@click.argument("desired", metavar="DESIRED")
@click.option("--out", "out_path", metavar="RECORDING", required=True,
              help="Recording to write (.mat, .csv or .h5).")
@click.option("--format", "fmt", type=click.Choice(FORMATS), default=None,
              help="Recording format (default: from the file name, .mat in the plan's MAT "
              "flavour); dspace: ControlDesk-style MAT v7.3.")
@seed_option("Seed of the twin's parameter mismatch (the same plant for every trial) "
             "and, with the trial number, of its sensor noise.")
@valves_option("Valve map of the twin (default: identified on it, as run does).")
@no_noise_option()
@no_mismatch_option()
@mismatch_scale_option("The default mismatch ranges times K (default 1), as 'run "
                       "--mismatch-scale'.")
@json_option()
def play(plan_dir: str, desired: str, out_path: str, fmt: str | None, seed: int,
         valves_path: str | None, no_noise: bool, no_mismatch: bool,
         mismatch_scale: float | None, as_json: bool) -> None:
    """Run one trial of PLAN_DIR with the DESIRED trajectory on the twin; write RECORDING.

    The twin starts at rest at home; the controller follows the approach, the desired
    trajectory and the return move; the recording holds what a target logs (t, x_d,
    x_meas, pressures, valve inputs) and, because the twin is the plant, its TRUE
    cylinder positions and end effector.

    Exit status 3 when the safety supervisor stops the trial (no recording is written;
    with --json the trip report is printed under "fault").
    """
    from tumourmimic.cli.motion_options import output_path
    from tumourmimic.control.valve_map import load_valve_map
    from tumourmimic.experiment.play import PlayFault, play_trial
    from tumourmimic.io.recordings import SignalTable, write_table
    from tumourmimic.offline.plan import load_plan, plan_setup

    plan = load_plan(plan_dir)
    if fmt is None:
        # from the file name; a .mat in the plan's MAT flavour
        suffix = Path(out_path).suffix.lower()
        fmt = {".csv": "csv", ".h5": "h5", ".hdf5": "h5"}.get(
            suffix, plan.fmt if SUFFIX[plan.fmt] == ".mat" else "mat")
    out = output_path(out_path, "--out", (SUFFIX[fmt],))
    assert out is not None
    seed_n = seed
    x_d, trial = read_desired(desired, plan)
    nominal, params, _ = plan_setup(plan)
    valve_map = load_valve_map(valves_path) if valves_path else None
    try:
        res = play_trial(plan, x_d, trial, nominal, params, seed=seed_n,
                         valve_map=valve_map, sensor_noise=not no_noise,
                         mismatch=twin_mismatch(no_mismatch, mismatch_scale))
    except PlayFault as fault:
        # a detected fault, not a user mistake: exit 3 as `run`; no recording is written
        if as_json:
            click.echo(json.dumps({"trial": trial, "recording": None,
                                   "fault": fault.report}))
        click.echo(f"tumourmimic: {fault}", err=True)
        sys.exit(EXIT_FAULT)
    meta = {"kind": "recording", "plan_hash": plan.hash, "trial": trial,
            "plant": f"digital twin of {nominal.name}, seed {seed_n}"
                     + (", no mismatch" if no_mismatch else
                        f", mismatch ranges x {mismatch_scale:g}"
                        if mismatch_scale is not None else ""),
            "desired": str(Path(desired).name), "rate_hz": float(plan.info["rate_hz"])}
    write_table(out, SignalTable(res.signals, res.units, res.descriptions, meta,
                                 group=f"trial_{trial:03d}"), fmt)
    summary = {"trial": trial, "recording": str(out), "format": fmt,
               "true": {k: (round(v, 6) if isinstance(v, float) else
                            {a: round(x, 6) for a, x in v.items()})
                        for k, v in res.true_metrics.items()},
               "error_basis": "end-effector |r_true - r_ref| from the twin's true state, "
                              "scored samples",
               "valve_map": res.identification, "reference_guard": res.guard_events}
    if as_json:
        click.echo(json.dumps(summary))
        return
    t = summary["true"]
    click.echo(f"trial {trial} on the twin: true end-effector error RMS {t['rms_mm']:.4f} mm, "
               f"max {t['max_mm']:.4f} mm (scored samples)")
    for ev in res.guard_events:
        click.echo(f"  reference guard: {ev}")
    click.echo(f"  wrote {out}")
