"""The motion page's check: the run's reference and its feasibility on the rig.

The check is the one a run makes before it starts
(:func:`~tumourmimic.experiment.runner.check_schedule_feasible`): lead-in, one trial and
lead-out of the run's schedule against the rig's workspace, speed and acceleration
limits, with times from the start of the run. Here every violation is returned (not
raised) so the page can list and highlight them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tumourmimic.motion import FeasibilityReport

#: Largest number of points per line the page draws.
MAX_PLOT_POINTS = 3000


@dataclass(frozen=True)
class MotionCheck:
    """The reference of a run (decimated for display) and its feasibility report."""

    description: str
    t_s: np.ndarray          # (M,) s from the start of the run
    position_mm: np.ndarray  # (M, 3) LR, AP, CC
    report: FeasibilityReport
    periodic: bool
    notes: tuple[str, ...]
    source_duration_s: float | None  # a trace's length (None for a periodic model)

    @property
    def violations(self) -> list[dict[str, Any]]:
        """Each violation as a dict (axis, kind, interval, worst value, limit)."""
        return [v.as_dict() for v in self.report.violations]


def check_motion(source: str, opts: dict[str, Any], *, duration_s: float | None = None,
                 seed: int = 0) -> MotionCheck:
    """Build the motion as ``tumourmimic run`` would and check it on the default rig.

    ``opts`` holds the motion options as the CLI's texts (``period``, ``shape``,
    ``amplitude``, ``start`` ...). Raises a :class:`~tumourmimic.errors.TumourMimicError`
    for a bad value or an unreadable trace.
    """
    from tumourmimic.cli.motion_options import build_motion
    from tumourmimic.control.parameters import load_controller_params
    from tumourmimic.experiment.runner import schedule_feasibility
    from tumourmimic.experiment.schedule import Schedule
    from tumourmimic.rig import load_rig

    choice = build_motion(source, opts, seed)
    rig = load_rig()
    rate = load_controller_params().rates.control_rate_hz
    schedule = Schedule(choice.motion, rate, 1, start_s=choice.start_s, duration_s=duration_s)
    samples, report = schedule_feasibility(schedule, rig)
    t, flag = samples.t_s, samples.flag_mm
    step = max(1, int(np.ceil(t.size / MAX_PLOT_POINTS)))
    return MotionCheck(schedule.motion.description, t[::step], flag[0, ::step],
                       report, schedule.periodic, tuple(choice.notes),
                       getattr(choice.motion, "duration_s", None))
