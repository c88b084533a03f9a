"""The list of CLI commands; each command module adds itself here."""

from __future__ import annotations

import click

ALL: list[click.Command] = []
