"""Command-line interface: ``tumourmimic COMMAND``.

Each command lives in its own module of this package and is registered on :data:`main`.
A :class:`~tumourmimic.errors.TumourMimicError` raised anywhere below becomes one line on
stderr and exit status 2; SIGINT and SIGTERM become one line and exit status 130 or 143
(:mod:`tumourmimic.cli.interrupts`); any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

import sys
import threading
from typing import Any

import click

from tumourmimic import __version__
from tumourmimic.cli.error_line import (
    EXIT_USAGE,
    command_options,
    error_line,
    remaining_args,
    renamed_for_user,
)
from tumourmimic.errors import TumourMimicError


class _Group(click.Group):
    """Click group that turns user errors into one line and exit status 2.

    Both the package's own errors and click's usage errors are written as
    ``tumourmimic: error: <where>: <what>`` (see :mod:`tumourmimic.cli.error_line`).
    """

    def main(self, args: Any = None, prog_name: str | None = None,  # type: ignore[override]
             complete_var: str | None = None, standalone_mode: bool = True,
             **extra: Any) -> Any:
        prog_name = prog_name or "tumourmimic"   # also under `python -m tumourmimic`
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.exceptions.NoArgsIsHelpError as err:
            err.show()   # plain `tumourmimic`: the help text, as click shows it
            sys.exit(err.exit_code)
        except (TumourMimicError, click.ClickException) as err:
            click.echo(error_line(getattr(err, "for_user", err)), err=True)
            sys.exit(EXIT_USAGE)
        except click.Abort:
            click.echo("Aborted!", err=True)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) and not isinstance(rv, bool) else 0)

    def invoke(self, ctx: click.Context) -> Any:
        from tumourmimic.cli.interrupts import Interrupted, guarded

        args = remaining_args(ctx)
        try:
            with guarded():
                return super().invoke(ctx)
        except TumourMimicError as err:
            # name the option the user typed, not the library's parameter
            err.for_user = renamed_for_user(  # type: ignore[attr-defined]
                err, *command_options(self, ctx, args))
            raise
        except Interrupted as stop:
            # SIGINT / SIGTERM: one line, 130 / 143 (see cli.interrupts)
            click.echo(f"tumourmimic: {stop}", err=True)
            # The one line is said: what a stopped worker pool's threads and exit handlers
            # report while the interpreter shuts down (a pipe already closed, a broken
            # pool) is not the user's concern.
            sys.unraisablehook = _quiet
            threading.excepthook = _quiet
            sys.exit(stop.exit_status)


def _quiet(info: Any) -> None:
    """An unraisable-exception or thread-exception hook that prints nothing."""


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="tumourmimic")
def main() -> None:
    """Lung-tumour mimic: motion library, digital twin, cascaded control and ILC."""


def _register() -> None:
    # Imported here, not at the top, so that each command module may import the heavy
    # parts of the package without slowing down `tumourmimic --help`.
    from tumourmimic.cli import commands

    for command in commands.ALL:
        main.add_command(command)


_register()
