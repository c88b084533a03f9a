"""The one error format of the CLI: ``tumourmimic: error: <where>: <what>``, exit status 2.

"where" is what the user typed: the option (``--trials``), the file and key
(``rig.toml: pneumatics.supply_pressure_gauge_bar, line 42``), or the command
(``tumourmimic twin``); "what" says what was wrong and what is allowed. Click's own usage
errors (an unknown option, a value outside a click type's range, a missing argument) are
written the same way, not as click's three-line ``Usage:`` block.
"""

from __future__ import annotations

import re

import click

from tumourmimic.errors import TumourMimicError

#: Exit status of a user error.
EXIT_USAGE = 2
#: Exit status of a command the safety supervisor ended on a detected fault.
EXIT_FAULT = 3
PREFIX = "tumourmimic: error: "


def _sentence(text: str) -> str:
    # Click's messages are sentences ("No such command 'x'."); ours are clauses.
    text = text.strip().rstrip(".")
    return text[:1].lower() + text[1:] if text[:2] != text[:2].upper() else text


def click_error_line(err: click.ClickException) -> str:
    """The one-line form of a click error (without the ``tumourmimic: error:`` prefix)."""
    if isinstance(err, click.BadParameter):
        param = err.param
        where = err.param_hint if isinstance(err.param_hint, str) else None
        if where is None and param is not None:
            opts = [o for o in getattr(param, "opts", []) if o.startswith("--")]
            where = opts[0] if opts else param.human_readable_name
        if isinstance(err, click.MissingParameter):
            kind = "option" if isinstance(param, click.Option) else "argument"
            what = f"this {kind} is required"
        else:
            what = err.message
        return f"{where or 'tumourmimic'}: {_sentence(what)}"
    if isinstance(err, click.NoSuchOption):
        what = "no such option"
        if err.possibilities:
            what += f"; did you mean {', '.join(sorted(err.possibilities))}?"
        return f"{err.option_name}: {what}"
    if isinstance(err, click.BadOptionUsage):
        message = err.message
        prefix = f"Option '{err.option_name}' "
        if message.startswith(prefix):
            message = message[len(prefix):]
        return f"{err.option_name}: {_sentence(message)}"
    if isinstance(err, click.FileError):
        return f"{err.ui_filename}: {_sentence(err.message)}"
    if isinstance(err, click.UsageError):
        where = err.ctx.command_path if err.ctx is not None else "tumourmimic"
        return f"{where}: {_sentence(err.message)}"
    return f"tumourmimic: {_sentence(err.format_message())}"


def error_line(err: TumourMimicError | click.ClickException) -> str:
    """The full error line for a user error."""
    if isinstance(err, click.ClickException):
        return PREFIX + click_error_line(err)
    return PREFIX + str(err)


#: Library parameter names whose option has another name (library name -> click
#: parameter name). Library errors name their parameter (``tau_s``); the CLI shows the
#: option the user typed (``--period``). Where the names agree nothing is needed here.
PARAMETER_ALIASES: dict[str, str] = {
    "tau_s": "period",
    "shape_n": "shape",
    "amplitude_mm": "amplitude",
    "phase_rad": "phase",
    "offset_mm": "offset",
    "start_s": "start",
    "duration_s": "duration",
    "rate_hz": "rate",
    "ramp_s": "ramp",
    "ramp_in_s": "ramp",
    "ramp_out_s": "ramp",
    "outer_bandwidth_hz": "bandwidth",
    "observer_bandwidth_hz": "observer_bandwidth",
    "pressure_time_constant_s": "pressure_time_constant",
    "valve_map": "valves_path",
    "learned": "learned_path",
    "save_learned": "save_learned",
    "fault": "fault_texts",
    "faults": "fault_texts",
    "mapping": "map_text",
    "algorithm": "ilc",
    "out": "out_dir",
}

_IDENTIFIER = re.compile(r"^[a-z_][a-z0-9_]*$")
#: A library parameter named in a message: `name` in backquotes.
_QUOTED_PARAMETER = re.compile(r"`([a-z_][a-z0-9_]*)`")


def remaining_args(ctx: click.Context) -> list[str]:
    """The arguments a group has not parsed yet: its subcommand and that one's options."""
    protected = ctx.__dict__.get("_protected_args", ctx.__dict__.get("protected_args", []))
    return [*protected, *ctx.args]


def command_options(group: click.Group, ctx: click.Context, args: list[str]
                    ) -> tuple[dict[str, str], dict[str, str]]:
    """``{click parameter name: option}`` of the options the user typed in ``args``, and of
    every option of the command they run.

    ``args`` are the group's arguments (subcommand and its options); nested groups are
    followed. Only options given on the command line count as typed: an error about a
    value the user did not type must not name an option as its source; any option of the
    command may be what a message points the user to.
    """
    typed: dict[str, str] = {}
    every: dict[str, str] = {}
    command: click.Command | None = group
    parent = ctx
    rest = list(args)
    while isinstance(command, click.Group) and rest:
        try:
            name, sub, rest = command.resolve_command(parent, rest)
        except click.ClickException:
            return typed, every
        if sub is None or name is None:
            return typed, every
        try:
            sub_ctx = sub.make_context(name, list(rest), parent=parent, resilient_parsing=True)
        except click.ClickException:
            return typed, every
        for param in sub.params:
            if not isinstance(param, click.Option) or param.name is None:
                continue
            longs = [o for o in param.opts if o.startswith("--")]
            every[param.name] = longs[0] if longs else param.opts[0]
            if sub_ctx.get_parameter_source(param.name) in (
                    click.core.ParameterSource.COMMANDLINE,
                    click.core.ParameterSource.ENVIRONMENT):
                typed[param.name] = every[param.name]
        command, parent = sub, sub_ctx
        rest = remaining_args(sub_ctx)
    return typed, every


def _option_of(parameter: str, options: dict[str, str]) -> str | None:
    return options.get(PARAMETER_ALIASES.get(parameter, parameter)) or options.get(parameter)


def renamed_for_user(err: TumourMimicError, typed: dict[str, str],
                     options: dict[str, str] | None = None) -> TumourMimicError:
    """``err`` naming the option the user typed instead of the library parameter.

    The source becomes the typed option of the parameter it names; a parameter a message
    points to in backquotes (`` `allow_late_faults` ``) becomes that option of the command
    (``options``, every option: see :func:`command_options`) when it has one.
    """
    parameter = err.parameter
    if parameter is None and err.source is not None and _IDENTIFIER.match(err.source):
        parameter = err.source
    option = _option_of(parameter, typed) if parameter is not None else None

    def flag(m: re.Match[str]) -> str:
        return _option_of(m.group(1), options or {}) or m.group(0)

    message = _QUOTED_PARAMETER.sub(flag, err.message)
    if option is None and message == err.message:
        return err
    out = type(err).__new__(type(err))
    TumourMimicError.__init__(out, message, source=option or err.source,
                              line=None if option else err.line, parameter=parameter)
    return out
