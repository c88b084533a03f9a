"""``tumourmimic commission``: run the commissioning experiments, record them to a folder.

Listed in :data:`tumourmimic.cli.commands.ALL`. Exit status 0 when every experiment ran,
3 when commissioning stopped on a broken rig or a tripped limit (the folder keeps what
was measured), 2 for a user mistake.
"""

from __future__ import annotations

import json
import sys

import click

from tumourmimic.cli.options import (
    force_option,
    io_option,
    json_option,
    mismatch_scale_option,
    no_noise_option,
    rig_option,
    seed_option,
    twin_mismatch,
)
from tumourmimic.io import strict_json

#: Exit status of a commissioning that stopped (broken rig, tripped limit).
EXIT_STOPPED = 3


@click.command()
@click.option("--out", "out_dir", metavar="DIR", required=True,
              help="Commissioning folder: commission.h5, report.json (and truth.toml on "
              "the twin).")
@io_option("Commission a remote rig through its UDP I/O box (a box that can hold the "
           "pistons, e.g. 'tumourmimic twin serve'); no truth.toml.")
@rig_option("Nominal rig TOML (default: the shipped rig); on the twin, the true rig is drawn "
            "from it as in 'run'.")
@seed_option("Twin: seed of the hidden true rig and the noise (as 'run --seed').")
@mismatch_scale_option("Twin: the default mismatch ranges times K (default 1).")
@no_noise_option("Twin: switch the sensor noise off.")
@click.option("--experiments", metavar="LIST",
              help="Comma-separated subset of supply,zero,blocked,sweep,breakaway,step,"
              "oscillation (default: all, in that order).")
@click.option("--broken", type=click.Choice(["stuck-piston:1", "stuck-piston:2",
                                             "stuck-piston:3", "supply-off"]),
              help="Twin: break the rig (to check that commissioning stops cleanly).")
@force_option("Replace an existing --out folder as a whole.")
@json_option()
def commission(out_dir: str, io_url: str | None, rig_path: str | None, seed: int,
               mismatch_scale: float | None, no_noise: bool, experiments: str | None,
               broken: str | None, force: bool, as_json: bool) -> None:
    """Run the commissioning experiments on the rig (the digital twin by default).

    Blocked-piston charge/discharge (valves, dead volumes), constant-speed sweeps both
    ways (friction), breakaway (static friction), pressure steps and a modulated slide
    (mass), zero and scale checks against the end stops (sensor offsets), each limited
    in force, speed and stroke and watched by the commissioning supervisor. Fit the result with
    'tumourmimic calibrate DIR --out rig.toml'.
    """
    from dataclasses import replace

    from tumourmimic.commission.experiments import (
        EXPERIMENTS,
        CommissioningError,
        CommissionSettings,
    )
    from tumourmimic.commission.session import commission_on_twin
    from tumourmimic.errors import TumourMimicError
    from tumourmimic.io.atomic import atomic_directory, check_output_path
    from tumourmimic.rig import load_rig

    if io_url is not None:
        ctx = click.get_current_context()
        twin_only = [f"--{name.replace('_', '-')}" for name, given in (
            ("seed", ctx.get_parameter_source("seed") != click.core.ParameterSource.DEFAULT),
            ("mismatch_scale", mismatch_scale is not None), ("no_noise", no_noise),
            ("broken", broken is not None)) if given]
        if twin_only:
            raise TumourMimicError(f"{', '.join(twin_only)} choose the digital twin's hidden "
                                   "rig; a remote rig (--io) is what it is: give them to "
                                   "'tumourmimic twin serve' instead", source="--io")
    seed_n = seed
    mismatch = twin_mismatch(False, mismatch_scale)
    settings = CommissionSettings()
    if experiments is not None:
        chosen = tuple(e.strip() for e in experiments.split(",") if e.strip())
        bad = [e for e in chosen if e not in EXPERIMENTS]
        if bad or not chosen:
            raise TumourMimicError(f"unknown experiment(s) {', '.join(bad) or '(none)'}; "
                                   f"allowed: {', '.join(EXPERIMENTS)}", source="--experiments")
        settings = replace(settings, experiments=chosen)
    nominal = load_rig(rig_path)
    out = check_output_path(out_dir, "--out", force=force, directory=True)

    def progress(text: str) -> None:
        if not as_json:
            click.echo(text, err=True)

    # The folder appears only when its files are complete, also after a stop (it then
    # holds the records taken before it); an interrupt leaves no folder.
    stopped: CommissioningError | None = None
    link = None
    if io_url is not None:
        from tumourmimic.commission.link import commission_over_link, open_link

        link = open_link(io_url, settings)  # no box, wrong rate: one line, nothing written
    with atomic_directory(out, force=force) as tmp:
        try:
            if link is not None:
                report = commission_over_link(tmp, link, nominal, settings=settings,
                                              progress=progress)
            else:
                report = commission_on_twin(tmp, nominal, seed=seed_n, mismatch=mismatch,
                                            sensor_noise=not no_noise, broken=broken,
                                            settings=settings, progress=progress)
        except CommissioningError as err:
            stopped = err
            report = json.loads((tmp / "report.json").read_text())
    if stopped is not None:
        err = stopped
        if as_json:
            click.echo(strict_json.dumps(report))
        click.echo(f"tumourmimic: commissioning stopped: {err}", err=True)
        n = len(report["records"])
        click.echo(f"tumourmimic: the {n} record{'s' if n != 1 else ''} taken before the "
                   f"stop {'are' if n != 1 else 'is'} in {out}", err=True)
        sys.exit(EXIT_STOPPED)
    if as_json:
        click.echo(strict_json.dumps(report))
        return
    click.echo(f"commissioning complete: {len(report['records'])} records, "
               f"{report['simulated_s']:.1f} s of rig time in {report['wall_s']:.1f} s")
    if link is None:
        click.echo(f"  wrote {out / 'commission.h5'}, {out / 'report.json'}, "
                   f"{out / 'truth.toml'} (evaluation only)")
    else:
        click.echo(f"  wrote {out / 'commission.h5'}, {out / 'report.json'} (no truth: "
                   "the box does not tell its parameters)")
    click.echo(f"next: tumourmimic calibrate {out} --out rig.toml")
