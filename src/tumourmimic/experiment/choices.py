"""The named choices of an experiment (controllers, ILC algorithms), in a module light
enough for the CLI to build its option types from at start-up."""

from __future__ import annotations

from tumourmimic.errors import ControllerParameterError

#: Controllers an experiment can run.
CONTROLLER_CHOICES = ("cascaded", "pid")
#: Iterative learning control: off or one of the learning algorithms.
ILC_CHOICES = ("off", "heuristic", "norm-optimal")


def check_choices(controller: str, ilc: str) -> None:
    """Refuse a controller or an ILC that is not one of the choices.

    Raises
    ------
    ControllerParameterError
        Naming the parameter (``controller`` or ``ilc``) and the choices.
    """
    for value, choices, name, what in ((controller, CONTROLLER_CHOICES, "controller",
                                        "controller"), (ilc, ILC_CHOICES, "ilc", "ILC")):
        if value not in choices:
            raise ControllerParameterError(
                f"unknown {what} {value!r}; use one of {', '.join(choices)}", source=name)
