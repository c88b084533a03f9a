"""``tumourmimic bench``: how fast the closed loop, the controller and the start-up are."""

from __future__ import annotations

import sys

import click

from tumourmimic.cli.options import json_option
from tumourmimic.cli.types import Count
from tumourmimic.io import strict_json


@click.command("bench")
@json_option()
@click.option("--repeats", metavar="N", type=Count(1, 100), default=3, show_default=True,
              help="Median of N measurements.")
@click.option("--quick", is_flag=True,
              help="Short horizons, one warm start, no cold start (a first look, the tests).")
def bench(as_json: bool, repeats: int, quick: bool) -> None:
    """Benchmark on one core: real-time factor, scipy speed-up, controller step, start-up.

    Measures the full closed loop (twin, cascaded controller, heuristic ILC) in simulated
    seconds per wall second, the same loop with scipy's solve_ivp (RK45, rtol 1e-6) and
    its position difference, the controller's cost per 1 kHz step, and the wall time of
    `tumourmimic run --trials 10` with an empty and a warm numba cache. A full run takes
    a few minutes (each cold start compiles everything).
    """
    from tumourmimic.experiment.bench import BenchSettings, format_table, run_bench

    n = repeats
    settings = BenchSettings.quick(n) if quick else BenchSettings(repeats=n)

    def progress(stage: str) -> None:
        if not as_json:
            click.echo(f"  {stage} ...", file=sys.stderr)

    report = run_bench(settings, progress)
    if as_json:
        click.echo(strict_json.dumps(report))
        return
    click.echo(format_table(report))
