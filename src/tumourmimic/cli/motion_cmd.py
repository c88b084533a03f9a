"""``tumourmimic motion SOURCE``: sample a breathing model or a trace, check and show it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from tumourmimic.cli.motion_options import (
    MAX_START_S,
    build_motion,
    motion_options,
    output_path,
)
from tumourmimic.cli.options import force_option, json_option, seed_option
from tumourmimic.cli.types import Number
from tumourmimic.io import strict_json

DEFAULT_MODEL_DURATION_S = 60.0
DEFAULT_RATE_HZ = 500.0
#: Highest sample rate, Hz (the controller runs at 1 kHz).
MAX_RATE_HZ = 10_000.0
#: Longest ramp in or out, s.
MAX_RAMP_S = 60.0


def _round(value: float) -> float:
    return float(f"{value:.6g}")


def _per_axis(values: Any) -> dict[str, float]:
    from tumourmimic.motion import AXES

    return {axis: _round(float(v)) for axis, v in zip(AXES, values, strict=True)}


@click.command("motion")
@click.argument("source", required=False, default="seppenwoolde")
@motion_options
@seed_option("Seed of --irregular.")
@click.option("--duration", metavar="S", type=Number(0, MAX_START_S, min_open=True, unit="s"),
              help="Run length, s (models 60, files the rest).")
@click.option("--rate", metavar="HZ", type=Number(0, MAX_RATE_HZ, min_open=True, unit="Hz"),
              default=DEFAULT_RATE_HZ, show_default=True, help="Sample rate, Hz.")
@click.option("--ramp", metavar="S", type=Number(0, MAX_RAMP_S, unit="s"), default=0.0,
              help="Smooth ramp-in and ramp-out length, s.")
@click.option("--plot", "plot_path", metavar="FILE.png", help="Write an overview plot.")
@click.option("--export", "export_path", metavar="FILE.csv",
              help="Write the samples as CSV (never onto SOURCE itself).")
@force_option("Replace an existing --export file.")
@json_option()
def motion(
    source: str,
    seed: int,
    duration: float | None,
    rate: float,
    ramp: float,
    plot_path: str | None,
    export_path: str | None,
    force: bool,
    as_json: bool,
    **motion_opts: Any,
) -> None:
    """Sample SOURCE, check it against the rig's limits, and summarise, plot or export it.

    SOURCE is a model (seppenwoolde, sin, cos4, cos6, sawtooth, sharkfin, hysteresis3d;
    default seppenwoolde) or a trace file (.csv/.tsv with a header, .txt IntERAct,
    .vxp Varian RPM). Positions in mm, axes LR, AP, CC. Times in the report count from
    the start of the run (--start).
    """
    plot_file = output_path(plot_path, "--plot", (".png", ".pdf", ".svg"))
    export_file = output_path(export_path, "--export", (".csv",))
    if export_file is not None:
        from tumourmimic.io.atomic import check_output_path

        check_output_path(export_file, "--export", force=force, inputs=(source,))
    duration_s, rate_hz, ramp_s, seed_n = duration, rate, ramp, seed

    from tumourmimic.motion import check_feasibility, prepare_run, write_samples_csv

    choice = build_motion(source, motion_opts, seed_n)
    notes = choice.notes
    start_s = choice.start_s
    if choice.is_model and duration_s is None:
        duration_s = DEFAULT_MODEL_DURATION_S
    run = prepare_run(choice.motion, start_s=start_s, duration_s=duration_s, ramp_s=ramp_s)
    samples = run.sample(rate_hz)
    report = check_feasibility(samples)

    if export_file is not None:
        write_samples_csv(samples, export_file)
    if plot_file is not None:
        from tumourmimic.motion.plot import save_motion_plot

        save_motion_plot(samples, plot_file, report)

    summary = {
        "duration_s": _round(samples.duration_s),
        "samples": samples.n_samples,
        "rate_hz": _round(samples.rate_hz),
        "amplitude_mm": _per_axis(samples.peak_to_peak_mm()),
        "peak_velocity_mm_s": _per_axis(samples.peak_abs(1)),
        "peak_acceleration_mm_s2": _per_axis(samples.peak_abs(2)),
        "feasible": report.feasible,
        "problems": report.problems,
    }
    if as_json:
        click.echo(strict_json.dumps(summary))
        return
    if start_s:
        notes = (*notes, f"times count from the run start: source time = t + {start_s:g} s")
    _print_summary(samples.source, summary, notes, report, plot_file, export_file)


def _print_summary(
    source: str,
    summary: dict[str, Any],
    notes: tuple[str, ...],
    report: Any,
    plot_file: Path | None,
    export_file: Path | None,
) -> None:
    echo = click.echo
    echo(f"motion: {source}")
    echo(
        f"  {summary['duration_s']:g} s at {summary['rate_hz']:g} Hz: {summary['samples']} samples"
    )
    echo(f"  {'':22s}{'LR':>9s}{'AP':>9s}{'CC':>9s}")
    for key, label in (
        ("amplitude_mm", "peak-to-peak [mm]"),
        ("peak_velocity_mm_s", "max |v| [mm/s]"),
        ("peak_acceleration_mm_s2", "max |a| [mm/s^2]"),
    ):
        row = summary[key]
        echo(f"  {label:22s}" + "".join(f"{row[a]:9.3f}" for a in ("LR", "AP", "CC")))
    lim = report.limits
    echo(
        "  limits: workspace "
        + ", ".join(
            f"{a} [{lo:g}, {hi:g}]"
            for a, lo, hi in zip(
                ("LR", "AP", "CC"), lim.workspace_min_mm, lim.workspace_max_mm, strict=True
            )
        )
        + f" mm; |v| <= {max(lim.velocity_mm_s):g} mm/s; |a| <= "
        f"{max(lim.acceleration_mm_s2):g} mm/s^2"
    )
    for note in notes:
        echo(f"  note: {note}")
    if report.feasible:
        echo("  feasible: yes")
    else:
        problems = summary["problems"]
        echo(f"  feasible: NO, {len(problems)} violation(s):")
        for line in problems[:10]:
            echo(f"    - {line}")
        if len(problems) > 10:
            echo(f"    ... and {len(problems) - 10} more (see --json)")
    for label, path in (("plot", plot_file), ("samples", export_file)):
        if path is not None:
            echo(f"  wrote {label}: {path}")
