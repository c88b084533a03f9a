"""``tumourmimic calibrate``: fit the rig's parameters to a commissioning folder.

Listed in :data:`tumourmimic.cli.commands.ALL`.
"""

from __future__ import annotations

import click

from tumourmimic.cli.options import json_option
from tumourmimic.io import strict_json


@click.command()
@click.argument("commission_dir", metavar="COMMISSION_DIR")
@click.option("--out", "out_path", metavar="FILE.toml", required=True,
              help="Calibrated rig TOML (what 'run --rig' and 'run --nominal-rig' load); "
              "FILE_report.json, FILE_fit.png and FILE_controller.toml (the same with the "
              "nominal masses the controller was tuned with: for 'run --nominal-rig') are "
              "written next to it.")
@json_option()
def calibrate(commission_dir: str, out_path: str, as_json: bool) -> None:
    """Fit masses, friction, valves, dead volumes and sensor offsets to the records.

    scipy's least_squares fits each parameter group to the experiments that see it,
    simulated with the twin's own model; 95 % intervals come from the Jacobian. With a
    truth.toml in the folder (twin only, evaluation only) the errors against it and
    within_tolerance are reported too.
    """
    from tumourmimic.cli.motion_options import output_path
    from tumourmimic.commission.session import calibrate_dir

    path = output_path(out_path, "--out", (".toml",))
    assert path is not None
    summary = calibrate_dir(commission_dir, path)
    if as_json:
        click.echo(strict_json.dumps(summary))
        return
    click.echo(f"calibrated rig written to {path} ({summary['records']} records, "
               f"fit {summary['wall_s']:.1f} s)")
    errors = summary.get("errors_vs_truth", {})
    click.echo(f"  {'parameter':48s} {'value':>12s} {'95% CI +-':>10s}  {'vs truth':>9s}")
    for name, p in summary["parameters"].items():
        e = errors.get(name)
        err = "" if e is None else (f"{e * 1e6:+7.1f} um" if name.endswith("offset_m")
                                    else f"{e * 100:+7.2f} %")
        ci = "" if p["ci95"] is None else f"{p['ci95']:.3g}"
        click.echo(f"  {name:48s} {p['value']:12.5g} {ci:>10s}  {err:>9s}")
    for name, r in summary["residuals"].items():
        click.echo(f"  residual {name}: {r:.3g}")
    if "within_tolerance" in summary:
        click.echo(f"within tolerance of truth.toml (evaluation only): "
                   f"{'yes' if summary['within_tolerance'] else 'NO'}")
    click.echo(f"  wrote {path}, {summary['figure']}, {summary['controller_rig']} (for "
               "'run --nominal-rig': the calibrated rig with the nominal masses, see its "
               "header)")
