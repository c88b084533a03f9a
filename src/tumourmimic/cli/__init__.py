"""Command-line interface: ``tumourmimic COMMAND``.

Each command lives in its own module of this package and is registered on :data:`main`.
A :class:`~tumourmimic.errors.TumourMimicError` raised anywhere below becomes one line on
stderr and exit status 2; SIGINT and SIGTERM become one line and exit status 130 or 143
(:mod:`tumourmimic.cli.interrupts`); any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

import sys

import click

from tumourmimic import __version__
from tumourmimic.errors import TumourMimicError


class _Group(click.Group):
    """Click group that turns user errors into one line and exit status 2."""

    def invoke(self, ctx: click.Context):  # type: ignore[override]
        from tumourmimic.cli.interrupts import Interrupted, guarded

        try:
            with guarded():
                return super().invoke(ctx)
        except TumourMimicError as err:
            click.echo(f"tumourmimic: error: {err}", err=True)
            sys.exit(2)
        except Interrupted as stop:
            # SIGINT / SIGTERM: one line, 130 / 143 (see cli.interrupts)
            click.echo(f"tumourmimic: {stop}", err=True)
            sys.exit(stop.exit_status)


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
