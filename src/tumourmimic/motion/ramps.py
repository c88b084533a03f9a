r"""Start and end ramps, so that a run begins and ends at rest.

A ramped motion blends the deviation from a rest point in and out with the C3 window
:math:`w(t)` of :func:`tumourmimic.flags.window` (smoothstep ramps of
:math:`T_\mathrm{in}` and :math:`T_\mathrm{out}` at the ends of a run of :math:`D`):

.. math::

    r_\mathrm{ramp}(t) = p + w(t)\,\bigl(r(t) - p\bigr).

Derivatives follow exactly by the product rule,
:math:`r_\mathrm{ramp}^{(k)} = \sum_j \binom{k}{j} w^{(j)} (r - p)^{(k-j)}`. Because
:math:`S', S'', S'''` vanish at 0 and 1, the run starts and ends at :math:`p` with zero
velocity, acceleration and jerk, and the blend is C3 everywhere.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from tumourmimic.errors import MotionParameterError
from tumourmimic.flags import leibniz, window
from tumourmimic.motion.trajectory import Motion, Segment, as_times


class Ramped(Motion):
    """A finite motion with smooth ramp-in and ramp-out (see the module docstring).

    Parameters
    ----------
    motion : Motion
        The motion to ramp, in its own time; the run covers ``[0, duration_s]``.
    ramp_in_s : float
        Ramp-in length, s (0: start at full motion).
    ramp_out_s : float, optional
        Ramp-out length, s; default ``ramp_in_s``.
    duration_s : float, optional
        Run length D, s; default the motion's own (required for endless models).
    rest_mm : (3,) float, optional
        Rest point p (LR, AP, CC), mm; default the motion's position at t = 0, so the
        ramp-in starts where the motion does.

    Raises
    ------
    MotionParameterError
        Negative ramps, or ramps longer than the run together.
    """

    def __init__(
        self,
        motion: Motion,
        ramp_in_s: float,
        ramp_out_s: float | None = None,
        *,
        duration_s: float | None = None,
        rest_mm: ArrayLike | None = None,
    ):
        ramp_out_s = ramp_in_s if ramp_out_s is None else ramp_out_s
        for name, value in (("ramp_in_s", ramp_in_s), ("ramp_out_s", ramp_out_s)):
            if not (math.isfinite(value) and value >= 0):
                raise MotionParameterError(
                    f"a ramp must be a number of s >= 0, got {value:g}", source=name
                )
        duration_s = motion.duration_s if duration_s is None else duration_s
        if duration_s is None:
            raise MotionParameterError(
                "an endless motion needs a run duration", source="duration_s"
            )
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise MotionParameterError(
                f"the duration must be a positive number of s, got {duration_s:g}",
                source="duration_s",
            )
        if ramp_in_s + ramp_out_s > duration_s:
            raise MotionParameterError(
                f"ramps of {ramp_in_s:g} s in and {ramp_out_s:g} s out do not fit in a run "
                f"of {duration_s:g} s",
                source="ramp_s",
            )
        if rest_mm is None:
            rest = motion.flag_at(np.array([0.0]))[0, 0]
        else:
            rest = np.asarray(rest_mm, dtype=float).reshape(-1)
            if rest.size != 3 or not np.all(np.isfinite(rest)):
                raise MotionParameterError(
                    "the rest point needs three finite numbers (LR, AP, CC) in mm",
                    source="rest_mm",
                )
        self.motion = motion
        self.ramp_in_s = float(ramp_in_s)
        self.ramp_out_s = float(ramp_out_s)
        self._duration_s = float(duration_s)
        self.rest_mm = rest.copy()

    def flag_at(self, t_s: ArrayLike) -> np.ndarray:
        t = as_times(t_s)
        w = window(t, self._duration_s, self.ramp_in_s, self.ramp_out_s)
        out = np.zeros((4, t.size, 3))
        out[0] = self.rest_mm
        # Only instants inside the run touch the source, so a trace is never asked for a
        # time outside its samples.
        inside = (t >= 0) & (t <= self._duration_s)
        if np.any(inside):
            dev = self.motion.flag_at(t[inside])
            dev[0] -= self.rest_mm
            out[:, inside] += leibniz(w[:, inside, None], dev)
        return out

    @property
    def duration_s(self) -> float:
        return self._duration_s

    @property
    def description(self) -> str:
        return (
            f"{self.motion.description}, ramped {self.ramp_in_s:g} s in / {self.ramp_out_s:g} s out"
        )


def prepare_run(
    motion: Motion,
    *,
    start_s: float = 0.0,
    duration_s: float | None = None,
    ramp_s: float = 0.0,
) -> Motion:
    """The motion a run performs: a segment of ``motion``, optionally ramped in and out.

    Parameters
    ----------
    motion : Motion
        Model or trace.
    start_s : float
        Where the run starts in the motion's time, s (for instance 300 s into a trace).
    duration_s : float, optional
        Run length, s; default the rest of a finite motion (required for endless models).
    ramp_s : float
        Length of the ramp-in and of the ramp-out, s; 0 for none.

    Returns
    -------
    Motion
        Finite (``duration_s`` set), starting at t = 0.
    """
    run: Motion = Segment(motion, start_s, duration_s)
    if ramp_s:
        run = Ramped(run, ramp_s)
    return run
