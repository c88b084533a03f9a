"""The named choices of an experiment (controllers, ILC algorithms), in a module light
enough for the CLI to build its option types from at start-up."""

from __future__ import annotations

#: Controllers an experiment can run.
CONTROLLER_CHOICES = ("cascaded", "pid")
#: Iterative learning control: off or one of the learning algorithms.
ILC_CHOICES = ("off", "heuristic", "norm-optimal")
