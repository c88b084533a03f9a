"""``tumourmimic learn``: one ILC step from one recorded trial (see offline.learn)."""

from __future__ import annotations

import json
from typing import Any

import click

from tumourmimic.cli.options import json_option


@click.command("learn")
@click.argument("plan_dir", metavar="PLAN_DIR")
@click.argument("recording", metavar="RECORDING", required=False)
@click.option("--ilc", type=click.Choice(["heuristic", "norm-optimal"]), default=None,
              help="Learning law (default heuristic; fixed by the first learn call).")
@click.option("--map", "map_text", metavar="NAME=VAR[:UNIT],...",
              help="Variable names of the recording for t, x_d1..3, x_meas1..3, "
              "r_true_LR/AP/CC, optionally with a unit (e.g. x_meas1=Pos1:mm).")
@click.option("--reject", is_flag=True,
              help="Undo the last learn step: back to the previous desired trajectory.")
@click.option("--no-plot", is_flag=True, help="Do not write learn_NNN.png.")
@json_option()
def learn(plan_dir: str, recording: str | None, ilc: str | None, map_text: str | None,
          reject: bool, no_plot: bool, as_json: bool) -> None:
    """Learn from the RECORDING of the current trial; write the next desired trajectory.

    Runs the learner of `tumourmimic run` (its state is kept in PLAN_DIR, so the gain
    schedule and the guard carry on across calls) and writes desired_NNN, learn_NNN.json
    and learn_NNN.png (this trial's error, the correction, the learning curve). A refused
    recording changes nothing in PLAN_DIR.
    """
    from tumourmimic.offline.learn import LearnError, learn_step, parse_map, reject_last
    from tumourmimic.offline.plan import load_plan, plan_setup

    plan = load_plan(plan_dir)
    if reject:
        if recording is not None or ilc is not None or map_text is not None:
            raise LearnError("--reject takes no RECORDING, --ilc or --map", source="--reject")
        res = reject_last(plan)
        if as_json:
            click.echo(json.dumps(res.summary))
        else:
            s = res.summary
            click.echo(f"rejected trial {s['rejected_trial']}: its files moved to "
                       f"{s['moved_to']}; current desired trajectory {s['current_desired']}")
        return
    if recording is None:
        raise LearnError("give the RECORDING of the trial (or --reject)", source="learn")
    mapping = parse_map(map_text)
    nominal, params, valve_map = plan_setup(plan)

    from tumourmimic.control.feedforward import flatness_feedforward
    from tumourmimic.rig import kinematics

    res = learn_step(
        plan, recording, algorithm=ilc, mapping=mapping,
        end_effector=lambda x: kinematics.end_effector_from_cylinders(x, nominal.geometry),
        feedforward=lambda flag: flatness_feedforward(flag, nominal, params, valve_map),
        plot=not no_plot)
    if as_json:
        click.echo(json.dumps(res.summary))
        return
    _print(res.summary, res.written)


def _print(s: dict[str, Any], written: list[Any]) -> None:
    echo = click.echo
    r, m = s["rms_mm"], s["max_mm"]
    echo(f"trial {s['trial']} ({s['ilc']}): measured error, scored samples, mm")
    echo("  " + "  ".join(f"{k.replace('_', ' ')}: RMS {r[k]:.4f} max {m[k]:.4f}" for k in r))
    if "true" in s:
        echo(f"  true end effector (recording's r_true): RMS {s['true']['rms_mm']:.4f} "
             f"max {s['true']['max_mm']:.4f}")
    for ev in s["events"]:
        echo(f"  ILC, axis {ev['axis'] + 1}: {ev['action']}: {ev['detail']}")
    echo(f"next desired trajectory: {s['next_desired']}")
    for p in written:
        echo(f"  wrote {p}")
