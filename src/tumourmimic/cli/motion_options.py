"""Motion options shared by ``tumourmimic motion`` and ``tumourmimic run``.

Numeric options are taken as text and parsed here, so a bad value ends as one
:class:`~tumourmimic.errors.MotionParameterError` line naming the option (click's own
errors print a usage block instead).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click

from tumourmimic.errors import MotionParameterError

#: Option that carries each library parameter, for error messages.
OPTION_OF = {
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
_MODEL_ONLY = ("--period", "--shape", "--amplitude", "--phase", "--irregular")
_FILE_ONLY = ("--axes", "--scale")


def parse_number(text: str, option: str, *, positive: bool = False,
                 nonneg: bool = False) -> float:
    """A finite float from option text, or a MotionParameterError naming ``option``."""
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


def parse_triple(text: str, option: str) -> tuple[float, float, float]:
    """Three comma-separated numbers LR,AP,CC."""
    parts = text.split(",")
    if len(parts) != 3:
        raise MotionParameterError(
            f"{text!r}: give three comma-separated numbers LR,AP,CC (e.g. 2,4,12)",
            source=option,
        )
    a, b, c = (parse_number(p.strip(), option) for p in parts)
    return (a, b, c)


def parse_count(text: str, option: str, *, minimum: int = 0) -> int:
    """A whole number >= ``minimum``."""
    try:
        value = int(text)
    except ValueError:
        raise MotionParameterError(f"{text!r} is not a whole number", source=option) from None
    if value < minimum:
        raise MotionParameterError(f"must be >= {minimum}, got {text}", source=option)
    return value


def renamed(err: MotionParameterError) -> MotionParameterError:
    """The same error, naming the CLI option instead of the library parameter."""
    option = OPTION_OF.get(err.source or "")
    if option is None:
        return err
    return MotionParameterError(err.message, source=option, line=err.line)


def motion_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """Add the motion-source options (model parameters, file mapping, segment) to a command."""
    options = [
        click.option("--period", metavar="S", help="Breathing period, s (models; default 4)."),
        click.option("--shape", metavar="N",
                     help="n of cos^(2n): seppenwoolde (default 2), hysteresis3d (1)."),
        click.option("--amplitude", metavar="LR,AP,CC",
                     help="Peak-to-peak, mm (default 2,4,12)."),
        click.option("--phase", metavar="LR,AP,CC",
                     help="Phase, rad, in pi*t/tau - phi: pi is one cycle, positive delays "
                     "(seppenwoolde default 0,-0.3,0: AP leads)."),
        click.option("--offset", metavar="LR,AP,CC",
                     help="Middle of the motion (models) or shift (files), mm."),
        click.option("--irregular", is_flag=True,
                     help="Make seppenwoolde irregular (10 % amplitude, 5 % period "
                     "variation, drift, cardiac), drawn from --seed; without it the model "
                     "is exactly periodic."),
        click.option("--axes", metavar="MAP",
                     help="Axis map for files, e.g. LR=x,AP=-z,CC=y (sign flips)."),
        click.option("--scale", metavar="K",
                     help="Multiplier on file positions (.vxp: mm per mm of marker)."),
        click.option("--start", metavar="S", help="Start of the run in the source's time, s."),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def run_motion_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """``--motion SOURCE``, the motion options and ``--duration``: for ``run`` and ``study``."""
    command = click.option(
        "--duration", metavar="S",
        help="Trace or irregular model: length of the replayed segment, s (default 60).",
    )(command)
    command = motion_options(command)
    return click.option(
        "--motion", "source", metavar="SOURCE", default="seppenwoolde", show_default=True,
        help="Model name (seppenwoolde, sin, cos4, cos6, sawtooth, sharkfin, hysteresis3d) "
        "or trace file.",
    )(command)


@dataclass(frozen=True)
class MotionChoice:
    """What the motion options chose: the motion, whether it is a model, and notes."""

    motion: Any
    is_model: bool
    notes: tuple[str, ...]
    start_s: float


def build_motion(source: str, opts: dict[str, Any], seed: int) -> MotionChoice:
    """The :class:`~tumourmimic.motion.Motion` that SOURCE and the motion options describe.

    Parameters
    ----------
    source : str
        A model name of :data:`tumourmimic.motion.MODEL_NAMES` or a trace file path.
    opts : dict
        The values of the options added by :func:`motion_options` (text or None; the
        flag ``irregular`` a bool).
    seed : int
        Seed of an irregular model.
    """
    from tumourmimic.motion import MODEL_NAMES, load_trace, make_model

    given = {
        "--period": opts.get("period"), "--shape": opts.get("shape"),
        "--amplitude": opts.get("amplitude"), "--phase": opts.get("phase"),
        "--irregular": opts.get("irregular") or None,
        "--axes": opts.get("axes"), "--scale": opts.get("scale"),
    }
    is_model = source.lower() in MODEL_NAMES
    if not is_model and not Path(source).suffix:
        raise MotionParameterError(
            f"{source!r} is neither a model ({', '.join(MODEL_NAMES)}) nor a trace file "
            "(.csv, .tsv, .txt, .vxp)",
            source="SOURCE",
        )
    for option in _FILE_ONLY if is_model else _MODEL_ONLY:
        if given[option] is not None:
            applies = "trace files" if is_model else "models"
            raise MotionParameterError(f"applies to {applies} only", source=option)
    if opts.get("irregular") and source.lower() != "seppenwoolde":
        raise MotionParameterError(f"applies to seppenwoolde only, not {source}",
                                   source="--irregular")
    start = opts.get("start")
    start_s = parse_number(start, "--start", nonneg=True) if start is not None else 0.0
    offset = opts.get("offset")
    offset_mm = parse_triple(offset, "--offset") if offset is not None else None
    try:
        if is_model:
            period, shape = opts.get("period"), opts.get("shape")
            amplitude, phase = opts.get("amplitude"), opts.get("phase")
            model = make_model(
                source.lower(),
                tau_s=parse_number(period, "--period") if period is not None else None,
                shape_n=parse_number(shape, "--shape") if shape is not None else None,
                amplitude_mm=parse_triple(amplitude, "--amplitude") if amplitude else None,
                phase_rad=parse_triple(phase, "--phase") if phase is not None else None,
                offset_mm=offset_mm,
                seed=seed if opts.get("irregular") else None,
            )
            return MotionChoice(model, True, (), start_s)
        scale = opts.get("scale")
        trace = load_trace(
            source,
            axes=opts.get("axes"),
            scale=parse_number(scale, "--scale") if scale is not None else 1.0,
            offset_mm=offset_mm or (0.0, 0.0, 0.0),
        )
        return MotionChoice(trace, False, tuple(trace.notes), start_s)
    except MotionParameterError as err:
        raise renamed(err) from None


def output_path(text: str | None, option: str, suffixes: tuple[str, ...]) -> Path | None:
    """Check an output file option before any work is done (suffix, directory)."""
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
