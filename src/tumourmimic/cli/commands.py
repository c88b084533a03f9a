"""The list of CLI commands; each command module adds itself here."""

from __future__ import annotations

import click

from tumourmimic.cli.motion_cmd import motion
from tumourmimic.cli.twin_cmd import twin

ALL: list[click.Command] = []
ALL.append(motion)
ALL.append(twin)

from tumourmimic.cli.run_cmd import run  # noqa: E402

ALL.append(run)

from tumourmimic.cli.study_cmd import study  # noqa: E402

ALL.append(study)

from tumourmimic.cli.bench_cmd import bench  # noqa: E402

ALL.append(bench)
import tumourmimic.cli.identify_cmd  # noqa: E402, F401  (adds itself to ALL)
