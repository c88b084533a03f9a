"""The list of CLI commands; each command module adds itself here."""

from __future__ import annotations

import click

from tumourmimic.cli.motion_cmd import motion

ALL: list[click.Command] = []
ALL.append(motion)
