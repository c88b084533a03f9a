"""Options that several commands share, each declared once.

A declaration fixes what the option is: its name, the parameter it fills, its type,
default and metavar. The help text says what it does in the command at hand, so a command
whose use differs passes its own (``--seed`` seeds the twin in ``run`` but the sampling in
``study``); the default help is the common one. The motion options (``SOURCE``,
``--period``...) are in :mod:`tumourmimic.cli.motion_options`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

import click

from tumourmimic.cli.types import SEED, Count, Number
from tumourmimic.control.parameters import PROFILES
from tumourmimic.experiment.choices import CONTROLLER_CHOICES, ILC_CHOICES

if TYPE_CHECKING:
    from tumourmimic.rig.mismatch import ParameterMismatch

_F = TypeVar("_F", bound=Callable[..., Any])
Decorator = Callable[[_F], _F]

#: Trials of a run (and of each study sample) unless ``--trials`` says otherwise.
DEFAULT_TRIALS = 10
#: Most trials of one run.
MAX_TRIALS = 1000


def seed_option(help: str) -> Decorator:
    """``--seed N``: a seed, 0 by default."""
    return click.option("--seed", metavar="N", type=SEED, default=0, show_default=True,
                        help=help)


def no_noise_option(help: str = "Switch the sensor noise off.") -> Decorator:
    """``--no-noise``: the twin's sensors without noise."""
    return click.option("--no-noise", is_flag=True, help=help)


def no_mismatch_option() -> Decorator:
    """``--no-mismatch``: the twin is the nominal rig."""
    return click.option("--no-mismatch", is_flag=True,
                        help="Let the twin be exactly the nominal rig (no parameter mismatch).")


def mismatch_scale_option(help: str = "The default mismatch ranges times K (default 1)."
                          ) -> Decorator:
    """``--mismatch-scale K`` (``mismatch_scale``): the mismatch ranges scaled, K >= 0."""
    return click.option("--mismatch-scale", "mismatch_scale", metavar="K",
                        type=Number(0, None), help=help)


def twin_mismatch(no_mismatch: bool, mismatch_scale: float | None) -> ParameterMismatch:
    """The twin's mismatch ranges from ``--no-mismatch`` and ``--mismatch-scale K``: none,
    or the default ranges times K (1 when not given), as every twin command draws them."""
    from tumourmimic.rig.mismatch import ParameterMismatch

    if no_mismatch:
        return ParameterMismatch.none()
    return ParameterMismatch().scaled(mismatch_scale if mismatch_scale is not None else 1.0)


def rig_option(help: str = "Rig TOML (default: the shipped rig).") -> Decorator:
    """``--rig FILE`` (``rig_path``)."""
    return click.option("--rig", "rig_path", metavar="FILE", help=help)


def controller_config_option() -> Decorator:
    """``--controller-config FILE`` (``controller_path``)."""
    return click.option("--controller-config", "controller_path", metavar="FILE",
                        help="Controller TOML (default: the shipped profile, see --profile).")


def profile_option(help: str) -> Decorator:
    """``--profile``: one of the shipped controller profiles, ``accuracy`` by default."""
    return click.option("--profile", type=click.Choice(tuple(PROFILES)), default="accuracy",
                        show_default=True, help=help)


def controller_option(help: str) -> Decorator:
    """``--controller``: cascaded (the default) or pid."""
    return click.option("--controller", type=click.Choice(CONTROLLER_CHOICES),
                        default="cascaded", show_default=True, help=help)


def ilc_option() -> Decorator:
    """``--ilc``: the learning law of a run, heuristic by default."""
    return click.option("--ilc", type=click.Choice(ILC_CHOICES), default="heuristic",
                        show_default=True, help="Iterative learning control.")


def trials_option(help: str) -> Decorator:
    """``--trials N``: 1 to :data:`MAX_TRIALS`, :data:`DEFAULT_TRIALS` by default."""
    return click.option("--trials", metavar="N", type=Count(1, MAX_TRIALS),
                        default=DEFAULT_TRIALS, show_default=True, help=help)


def valves_option(help: str) -> Decorator:
    """``--valves FILE`` (``valves_path``): an identified valve map."""
    return click.option("--valves", "valves_path", metavar="FILE", help=help)


def io_option(help: str) -> Decorator:
    """``--io udp://HOST:PORT`` (``io_url``): the plant behind an I/O box."""
    return click.option("--io", "io_url", metavar="udp://HOST:PORT", help=help)


def results_folder_option(contents: str) -> Decorator:
    """``--out DIR`` (``out_dir``): a new results folder holding ``contents``.

    The folder appears only when complete (:func:`tumourmimic.io.atomic.atomic_directory`).
    """
    return click.option("--out", "out_dir", metavar="DIR",
                        help=f"Write {contents} as this new folder (it appears only when "
                        "complete).")


def force_option(help: str) -> Decorator:
    """``--force``: replace an existing output."""
    return click.option("--force", is_flag=True, help=help)


def json_option(help: str = "Print one JSON object.") -> Decorator:
    """``--json`` (``as_json``): the result as one JSON object on stdout."""
    return click.option("--json", "as_json", is_flag=True, help=help)
