"""The one list of CLI commands (and of ``twin`` subcommands).

A new command is a module of this package that defines one click command; it is added
here, and nowhere else. No command module imports this one.
"""

from __future__ import annotations

import click

from tumourmimic.cli.bench_cmd import bench
from tumourmimic.cli.calibrate_cmd import calibrate
from tumourmimic.cli.commission_cmd import commission
from tumourmimic.cli.console_cmd import console
from tumourmimic.cli.identify_cmd import identify
from tumourmimic.cli.learn_cmd import learn
from tumourmimic.cli.motion_cmd import motion
from tumourmimic.cli.plan_cmd import plan
from tumourmimic.cli.report_cmd import report
from tumourmimic.cli.run_cmd import run
from tumourmimic.cli.study_cmd import study
from tumourmimic.cli.twin_cmd import twin
from tumourmimic.cli.twin_play_cmd import play
from tumourmimic.cli.twin_serve_cmd import serve as twin_serve

#: Subcommands of ``tumourmimic twin``.
TWIN_SUBCOMMANDS: list[click.Command] = [play, twin_serve]

#: Top-level commands, in the order ``tumourmimic --help`` lists them.
ALL: list[click.Command] = [motion, twin, run, study, bench, identify,
                            report]
ALL += [commission, calibrate]
ALL += [plan, learn]
ALL += [console]

for _sub in TWIN_SUBCOMMANDS:
    twin.add_command(_sub)
