"""Motion options shared by ``tumourmimic motion``, ``run`` and ``study``.

The options carry click types (:mod:`tumourmimic.cli.types`): a number is finite, a
triple is three numbers. The physical ranges of the model parameters are the motion
library's (:mod:`tumourmimic.motion.models`), stated once there; its errors name the
library parameter (``tau_s``) and the CLI names the option the user typed (``--period``,
see :mod:`tumourmimic.cli.error_line`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click

from tumourmimic.cli.types import Count, Number, Triple
from tumourmimic.errors import MotionParameterError

_MODEL_ONLY = ("--period", "--shape", "--amplitude", "--phase", "--irregular")
_FILE_ONLY = ("--axes", "--scale")
#: Longest run segment, s (an hour: a QA run, not a day of recording).
MAX_RUN_S = 3600.0
#: Latest start inside a source, s.
MAX_START_S = 86400.0

#: The click type of each numeric motion option, by its name in ``opts``: the options use
#: them, and :func:`motion_values` converts a form's texts with the same checks and wording.
OPTION_TYPES: dict[str, click.ParamType] = {
    "period": Number(), "shape": Number(), "amplitude": Triple(), "phase": Triple(),
    "offset": Triple(), "scale": Number(), "start": Number(0, MAX_START_S, unit="s"),
}


def motion_values(opts: dict[str, Any]) -> dict[str, Any]:
    """``opts`` with each numeric option given as text (a web form's) converted by its type.

    Values that are already converted (click has done it for a command) pass unchanged;
    an empty text is "not given" (None). A bad text raises
    :class:`~tumourmimic.errors.MotionParameterError` naming the option.
    """
    out = dict(opts)
    for name, param_type in OPTION_TYPES.items():
        value = out.get(name)
        if isinstance(value, str):
            out[name] = (_converted(param_type, value, f"--{name}") if value.strip()
                         else None)
    return out


def motion_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """Add the motion-source options (model parameters, file mapping, segment) to a command."""
    options = [
        click.option("--period", metavar="S", type=OPTION_TYPES["period"],
                     help="Breathing period, s (models; default 4)."),
        click.option("--shape", metavar="N", type=OPTION_TYPES["shape"],
                     help="n of cos^(2n): seppenwoolde (default 2), hysteresis3d (1)."),
        click.option("--amplitude", metavar="LR,AP,CC", type=OPTION_TYPES["amplitude"],
                     help="Peak-to-peak, mm (default 2,4,12)."),
        click.option("--phase", metavar="LR,AP,CC", type=OPTION_TYPES["phase"],
                     help="Phase, rad, in pi*t/tau - phi: pi is one cycle, positive delays "
                     "(seppenwoolde default 0,-0.3,0: AP leads)."),
        click.option("--offset", metavar="LR,AP,CC", type=OPTION_TYPES["offset"],
                     help="Middle of the motion (models) or shift (files), mm."),
        click.option("--irregular", is_flag=True,
                     help="Make seppenwoolde irregular (10 % amplitude, 5 % period "
                     "variation, drift, cardiac), drawn from --seed; without it the model "
                     "is exactly periodic."),
        click.option("--axes", metavar="MAP",
                     help="Axis map for files, e.g. LR=x,AP=-z,CC=y (sign flips)."),
        click.option("--scale", metavar="K", type=OPTION_TYPES["scale"],
                     help="Multiplier on file positions (.vxp: mm per mm of marker)."),
        click.option("--start", metavar="S", type=OPTION_TYPES["start"],
                     help="Start of the run in the source's time, s."),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def run_motion_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """``--motion SOURCE``, the motion options and ``--duration``: for ``run`` and ``study``."""
    command = click.option(
        "--duration", metavar="S", type=Number(0, MAX_RUN_S, min_open=True, unit="s"),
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


def build_motion(source: str, opts: dict[str, Any], seed: int, *,
                 source_option: str | None = None) -> MotionChoice:
    """The :class:`~tumourmimic.motion.Motion` that SOURCE and the motion options describe.

    Parameters
    ----------
    source : str
        A model name of :data:`tumourmimic.motion.MODEL_NAMES` or a trace file path.
    opts : dict
        The values of the options added by :func:`motion_options` (None when not given;
        the flag ``irregular`` a bool).
    seed : int
        Seed of an irregular model.
    source_option : str, optional
        The option that gave ``source`` (``--motion``); None when it is an argument, and
        an error then names the source itself.
    """
    from tumourmimic.motion import MODEL_NAMES, load_trace, make_model

    opts = motion_values(opts)
    given = {
        "--period": opts.get("period"), "--shape": opts.get("shape"),
        "--amplitude": opts.get("amplitude"), "--phase": opts.get("phase"),
        "--irregular": opts.get("irregular") or None,
        "--axes": opts.get("axes"), "--scale": opts.get("scale"),
    }
    is_model = source.lower() in MODEL_NAMES
    if not is_model and not Path(source).suffix:
        raise MotionParameterError(
            f"neither a model ({', '.join(MODEL_NAMES)}) nor a trace file "
            "(.csv, .tsv, .txt, .vxp)",
            source=source_option or source,
        )
    for option in _FILE_ONLY if is_model else _MODEL_ONLY:
        if given[option] is not None:
            applies = "trace files" if is_model else "models"
            raise MotionParameterError(f"applies to {applies} only", source=option)
    if opts.get("irregular") and source.lower() != "seppenwoolde":
        raise MotionParameterError(f"applies to seppenwoolde only, not {source}",
                                   source="--irregular")
    start = opts.get("start")
    start_s = start if start is not None else 0.0
    offset_mm = opts.get("offset")
    if is_model:
        model = make_model(
            source.lower(),
            tau_s=opts.get("period"),
            shape_n=opts.get("shape"),
            amplitude_mm=opts.get("amplitude"),
            phase_rad=opts.get("phase"),
            offset_mm=offset_mm,
            seed=seed if opts.get("irregular") else None,
        )
        return MotionChoice(model, True, (), start_s)
    scale = opts.get("scale")
    trace = load_trace(
        source,
        axes=opts.get("axes"),
        scale=scale if scale is not None else 1.0,
        offset_mm=offset_mm or (0.0, 0.0, 0.0),
    )
    return MotionChoice(trace, False, tuple(trace.notes), start_s)


def output_path(text: str | None, option: str, suffixes: tuple[str, ...]) -> Path | None:
    """Check an output file option before any work is done (suffix, directory)."""
    if text is None:
        return None
    path = Path(text)
    if path.suffix.lower() not in suffixes:
        raise MotionParameterError(
            f"{text!r}: the file name must end in {' or '.join(suffixes)}", source=option
        )
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise MotionParameterError(f"the directory of {text!r} does not exist", source=option)
    if path.is_dir():
        raise MotionParameterError(f"{text!r} is a directory, not a file", source=option)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise MotionParameterError(f"the directory of {text!r} is not writable", source=option)
    return path


# ----------------------------------------------------------------------------- option text
# For a command whose options are still plain text: the same checks and wording as the
# click types of :mod:`tumourmimic.cli.types` (prefer those types on the option itself).


def _converted(param_type: click.ParamType, text: str, option: str) -> Any:
    try:
        return param_type.convert(text, None, None)
    except click.BadParameter as err:
        raise MotionParameterError(err.message, source=option) from None


def parse_number(text: str, option: str, *, positive: bool = False,
                 nonneg: bool = False) -> float:
    """A finite float from option text (> 0 with ``positive``, >= 0 with ``nonneg``)."""
    low = 0.0 if positive or nonneg else None
    return _converted(Number(low, None, min_open=positive), text, option)


def parse_count(text: str, option: str, *, minimum: int = 0) -> int:
    """A whole number >= ``minimum`` from option text."""
    return _converted(Count(minimum, None), text, option)


def parse_triple(text: str, option: str) -> tuple[float, float, float]:
    """Three comma-separated finite numbers LR,AP,CC from option text."""
    return _converted(Triple(), text, option)
