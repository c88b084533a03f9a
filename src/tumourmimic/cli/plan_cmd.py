"""``tumourmimic plan``: what a real-time target needs to run a motion (see offline.plan)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from tumourmimic.cli.motion_options import build_motion, parse_number, run_motion_options
from tumourmimic.cli.options import (
    controller_config_option,
    force_option,
    json_option,
    profile_option,
    rig_option,
    seed_option,
    valves_option,
)
from tumourmimic.io.table_formats import FORMATS


@click.command("plan")
@run_motion_options
@rig_option()
@controller_config_option()
@profile_option("Shipped controller tuning.")
@valves_option("Identified valve map of the rig (tumourmimic identify); default: identified "
               "on a twin of the nominal rig.")
@click.option("--rate", metavar="HZ", help="The target's sample rate, Hz (default: the "
              "controller's, 1000).")
@click.option("--format", "fmt", type=click.Choice(FORMATS), default="mat", show_default=True,
              help="File format: MAT v5, MAT v7.3, ControlDesk-style MAT v7.3, CSV, HDF5.")
@click.option("--out", "out_dir", metavar="PLAN_DIR", required=True,
              help="Directory to create (must be new or empty).")
@force_option("Replace a non-empty PLAN_DIR.")
@seed_option("Seed of an irregular model.")
@json_option()
def plan(source: str, duration: str | None, rig_path: str | None, controller_path: str | None,
         profile: str, valves_path: str | None, rate: str | None, fmt: str, out_dir: str,
         force: bool, seed: int, as_json: bool, **motion_opts: Any) -> None:
    """Plan a motion for a rig whose loops run on a real-time target.

    Writes PLAN_DIR: per cylinder the reference and its derivatives to jerk, the
    flatness-based feedforward (desired chamber pressures, feedforward valve inputs),
    the approach and return moves, the first desired trajectory desired_001 (the
    reference) and plan.json with the content hash. Then run a trial on the target (or
    `tumourmimic twin play`) and learn from its recording with `tumourmimic learn`.
    """
    from tumourmimic.control.parameters import load_controller_params
    from tumourmimic.control.valve_map import load_valve_map, parse_valve_map
    from tumourmimic.offline.plan import build_plan, check_plan_dir, with_rate, write_plan
    from tumourmimic.rig import load_rig

    out = Path(out_dir)
    check_plan_dir(out, force)  # refuse before the work
    seed_n = seed
    duration_s = (parse_number(duration, "--duration", positive=True)
                  if duration is not None else None)
    rate_hz = parse_number(rate, "--rate", positive=True) if rate is not None else None
    nominal = load_rig(rig_path)
    params = with_rate(load_controller_params(controller_path, profile=profile), rate_hz)
    choice = build_motion(source, motion_opts, seed_n, source_option="--motion")
    if valves_path:
        valve_map = load_valve_map(valves_path)
        valves_how = str(Path(valves_path).resolve())
    else:
        from tumourmimic.experiment.closed_loop import identify_on_twin

        # as written to state/valve_map.toml, so that learn computes with the same map
        valve_map = parse_valve_map(identify_on_twin(nominal, nominal, seed=0,
                                                     sensor_noise=False).valve_map.to_toml())
        valves_how = "identified on a twin of the nominal rig (no mismatch, no noise)"
    provenance = {
        "motion_source": source if choice.is_model else str(Path(source).resolve()),
        "duration_s": duration_s,
        "rig_file": str(Path(rig_path).resolve()) if rig_path else None,
        "controller_config": str(Path(controller_path).resolve()) if controller_path else None,
        "profile": profile,
        "valve_map": valves_how,
    }
    result = build_plan(choice.motion, nominal, params, valve_map, start_s=choice.start_s,
                        duration_s=duration_s, provenance=provenance)
    written = write_plan(out, result, fmt, force=force)
    summary = {k: result.info[k] for k in ("hash", "motion", "periodic", "rate_hz",
                                           "n_samples", "trial_s", "scoring", "valve_map",
                                           "feedforward_saturated_samples")}
    summary["plan_dir"] = str(out)
    summary["files"] = [str(p) for p in written]
    if as_json:
        click.echo(json.dumps(summary))
        return
    click.echo(f"plan {result.hash[:12]}: {result.info['motion']}")
    click.echo(f"  {result.info['scoring']}")
    click.echo(f"  {result.n_samples} samples at {result.info['rate_hz']:g} Hz; valve map "
               f"{valves_how}")
    if summary["feedforward_saturated_samples"]:
        click.echo(f"  note: the force allocation saturates on "
                   f"{summary['feedforward_saturated_samples']} samples of the feedforward")
    for p in written:
        click.echo(f"  wrote {p}")
