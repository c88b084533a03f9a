"""``tumourmimic motion SOURCE``: sample a breathing model or a trace, check and show it."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import click

from tumourmimic.errors import MotionParameterError

# Numeric options are taken as text and parsed here, so a bad value ends as one
# MotionParameterError line naming the option (click's own errors print a usage block).

#: Option that carries each library parameter, for error messages.
_OPTION_OF = {
    "tau_s": "--period",
    "shape_n": "--shape",
    "amplitude_mm": "--amplitude",
    "phase_rad": "--phase",
    "offset_mm": "--offset",
    "seed": "--seed",
    "axes": "--axes",
    "scale": "--scale",
    "start_s": "--start",
    "duration_s": "--duration",
    "rate_hz": "--rate",
    "ramp_s": "--ramp",
    "ramp_in_s": "--ramp",
    "ramp_out_s": "--ramp",
}
DEFAULT_MODEL_DURATION_S = 60.0
DEFAULT_RATE_HZ = 500.0
_MODEL_ONLY = ("--period", "--shape", "--amplitude", "--phase", "--seed")
_FILE_ONLY = ("--axes", "--scale")


def _number(text: str, option: str, *, positive: bool = False, nonneg: bool = False) -> float:
    try:
        value = float(text)
    except ValueError:
        raise MotionParameterError(f"{text!r} is not a number", source=option) from None
    if not math.isfinite(value):
        raise MotionParameterError(f"{text!r} is not a finite number", source=option)
    if positive and value <= 0:
        raise MotionParameterError(f"must be positive, got {text}", source=option)
    if nonneg and value < 0:
        raise MotionParameterError(f"must be >= 0, got {text}", source=option)
    return value


def _triple(text: str, option: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise MotionParameterError(
            f"{text!r}: give three comma-separated numbers LR,AP,CC (e.g. 2,4,12)",
            source=option,
        )
    a, b, c = (_number(p.strip(), option) for p in parts)
    return (a, b, c)


def _integer(text: str, option: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise MotionParameterError(f"{text!r} is not an integer", source=option) from None
    if value < 0:
        raise MotionParameterError(f"must be >= 0, got {text}", source=option)
    return value


def _output(text: str | None, option: str, suffixes: tuple[str, ...]) -> Path | None:
    if text is None:
        return None
    path = Path(text)
    if path.suffix.lower() not in suffixes:
        raise MotionParameterError(
            f"{text!r}: the file name must end in {' or '.join(suffixes)}", source=option
        )
    if not (path.parent if str(path.parent) else Path(".")).is_dir():
        raise MotionParameterError(f"the directory of {text!r} does not exist", source=option)
    if path.is_dir():
        raise MotionParameterError(f"{text!r} is a directory", source=option)
    return path


def _renamed(err: MotionParameterError) -> MotionParameterError:
    """The same error, naming the CLI option instead of the library parameter."""
    option = _OPTION_OF.get(err.source or "")
    if option is None:
        return err
    return MotionParameterError(err.message, source=option, line=err.line)


def _round(value: float) -> float:
    return float(f"{value:.6g}")


def _per_axis(values: Any) -> dict[str, float]:
    from tumourmimic.motion import AXES

    return {axis: _round(float(v)) for axis, v in zip(AXES, values, strict=True)}


@click.command("motion")
@click.argument("source", required=False, default="seppenwoolde")
@click.option("--period", metavar="S", help="Breathing period, s (models; default 4).")
@click.option(
    "--shape", metavar="N", help="n of cos^(2n): seppenwoolde (default 2), hysteresis3d (1)."
)
@click.option("--amplitude", metavar="LR,AP,CC", help="Peak-to-peak, mm (default 2,4,12).")
@click.option(
    "--phase",
    metavar="LR,AP,CC",
    help="Phase, rad, in pi*t/tau - phi: pi is one cycle, positive delays "
    "(seppenwoolde default 0,-0.3,0: AP leads).",
)
@click.option(
    "--offset", metavar="LR,AP,CC", help="Middle of the motion (models) or shift (files), mm."
)
@click.option(
    "--seed",
    metavar="N",
    help="Make seppenwoolde irregular (10 % amplitude, 5 % period variation, drift, "
    "cardiac) from this seed; without it the model is exactly periodic.",
)
@click.option(
    "--axes", metavar="MAP", help="Axis map for files, e.g. LR=x,AP=-z,CC=y (sign flips)."
)
@click.option(
    "--scale", metavar="K", help="Multiplier on file positions (.vxp: mm per mm of marker)."
)
@click.option("--start", metavar="S", help="Start of the run in the source's time, s.")
@click.option("--duration", metavar="S", help="Run length, s (models 60, files the rest).")
@click.option("--rate", metavar="HZ", help="Sample rate, Hz (default 500).")
@click.option("--ramp", metavar="S", help="Smooth ramp-in and ramp-out length, s.")
@click.option("--plot", "plot_path", metavar="FILE.png", help="Write an overview plot.")
@click.option("--export", "export_path", metavar="FILE.csv", help="Write the samples as CSV.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def motion(
    source: str,
    period: str | None,
    shape: str | None,
    amplitude: str | None,
    phase: str | None,
    offset: str | None,
    seed: str | None,
    axes: str | None,
    scale: str | None,
    start: str | None,
    duration: str | None,
    rate: str | None,
    ramp: str | None,
    plot_path: str | None,
    export_path: str | None,
    as_json: bool,
) -> None:
    """Sample SOURCE, check it against the rig's limits, and summarise, plot or export it.

    SOURCE is a model (seppenwoolde, sin, cos4, cos6, sawtooth, sharkfin, hysteresis3d;
    default seppenwoolde) or a trace file (.csv/.tsv with a header, .txt IntERAct,
    .vxp Varian RPM). Positions in mm, axes LR, AP, CC. Times in the report count from
    the start of the run (--start).
    """
    given = {
        "--period": period,
        "--shape": shape,
        "--amplitude": amplitude,
        "--phase": phase,
        "--seed": seed,
        "--axes": axes,
        "--scale": scale,
    }
    plot_file = _output(plot_path, "--plot", (".png", ".pdf", ".svg"))
    export_file = _output(export_path, "--export", (".csv",))
    start_s = _number(start, "--start", nonneg=True) if start is not None else 0.0
    duration_s = _number(duration, "--duration", positive=True) if duration is not None else None
    rate_hz = _number(rate, "--rate", positive=True) if rate is not None else DEFAULT_RATE_HZ
    ramp_s = _number(ramp, "--ramp", nonneg=True) if ramp is not None else 0.0
    offset_mm = _triple(offset, "--offset") if offset is not None else None

    from tumourmimic.motion import (
        MODEL_NAMES,
        check_feasibility,
        load_trace,
        make_model,
        prepare_run,
        write_samples_csv,
    )

    is_model = source.lower() in MODEL_NAMES
    if not is_model and not Path(source).suffix:
        raise MotionParameterError(
            f"{source!r} is neither a model ({', '.join(MODEL_NAMES)}) nor a trace file "
            "(.csv, .tsv, .txt, .vxp)",
            source="SOURCE",
        )
    wrong = _FILE_ONLY if is_model else _MODEL_ONLY
    for option in wrong:
        if given[option] is not None:
            applies = "trace files" if is_model else "models"
            raise MotionParameterError(f"applies to {applies} only", source=option)
    try:
        notes: tuple[str, ...] = ()
        if is_model:
            model = make_model(
                source.lower(),
                tau_s=_number(period, "--period") if period is not None else None,
                shape_n=_number(shape, "--shape") if shape is not None else None,
                amplitude_mm=(_triple(amplitude, "--amplitude") if amplitude is not None else None),
                phase_rad=_triple(phase, "--phase") if phase is not None else None,
                offset_mm=offset_mm,
                seed=_integer(seed, "--seed") if seed is not None else None,
            )
            if duration_s is None:
                duration_s = DEFAULT_MODEL_DURATION_S
        else:
            model = load_trace(
                source,
                axes=axes,
                scale=_number(scale, "--scale") if scale is not None else 1.0,
                offset_mm=offset_mm or (0.0, 0.0, 0.0),
            )
            notes = model.notes
        run = prepare_run(model, start_s=start_s, duration_s=duration_s, ramp_s=ramp_s)
        samples = run.sample(rate_hz)
    except MotionParameterError as err:
        raise _renamed(err) from None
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
        click.echo(json.dumps(summary))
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
