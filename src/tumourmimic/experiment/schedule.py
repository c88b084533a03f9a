r"""The run's timeline: lead-in, trials and lead-out of the end-effector reference.

A run starts and ends at rest. What a *trial* is depends on the motion:

**Periodic motion** (a model with an exact period ``T``), continuous operation::

    lead-in  [0, T):            r(t) = S(t/T) m(t)         from rest at home, not scored
    trial j  [jT, (j+1)T):      r(t) = m(t)                j = 1..n, scored
    lead-out [(n+1)T, (n+2)T):  r(t) = (1 - S(t/T - n - 1)) m(t)   back to rest at home

with ``S`` the C3 smoothstep, so ``r`` and its first three derivatives are continuous at
every boundary and the motion phase runs on without a break. Every trial has the same
reference (one period of ``m``), which is what the ILC needs.

**Non-periodic motion** (a recorded trace or an irregular model), one segment of length
``D`` replayed ``n`` times::

    approach [0, T_a):   home -> p = m(t_0), a C3 rest-to-rest move, not scored
    replay j [0, D):     r(t) = p + w(t) (m(t_0 + t) - p),   w ramps in/out over R

``w`` is the C3 ramp window of :func:`tumourmimic.flags.window`, so each replay
starts and ends at rest at ``p``; only ``[R, D - R]`` of a replay is scored.

Everything here is in the end-effector frame, mm, with derivatives to jerk; the runner
maps it to cylinder space with the inverse kinematics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tumourmimic.errors import MotionParameterError
from tumourmimic.flags import leibniz, step, window
from tumourmimic.motion import Motion

#: Length of the ramp-in and ramp-out of every trace replay, s (not scored).
REPLAY_RAMP_S = 2.0
#: Shortest approach move from home to the first point of a trace, s.
MIN_APPROACH_S = 2.0
#: Peak speed of the approach move, mm/s (the C3 smoothstep peaks at 35/16 of the mean).
APPROACH_SPEED_MM_S = 10.0
#: Segment length of a trace replay when the user gives none, s.
DEFAULT_SEGMENT_S = 60.0


@dataclass(frozen=True)
class Piece:
    """One stretch of the run with its end-effector reference flag.

    Attributes
    ----------
    kind : "lead-in", "trial", "lead-out" or "approach"
    trial : int, 1-based trial number (0 for the others)
    flag_mm : ndarray, shape (4, N, 3), mm and derivatives, axes (LR, AP, CC)
    scored : ndarray of bool, shape (N,): samples that count for the metrics
    """

    kind: str
    trial: int
    flag_mm: np.ndarray
    scored: np.ndarray


class Schedule:
    """The whole run as pieces of reference, sampled at the control rate.

    Parameters
    ----------
    motion : Motion
        Model or trace, mm.
    rate_hz : float
        Control rate, Hz.
    trials : int
        Number of trials (periods or replays).
    start_s : float
        Non-periodic: start of the segment in the motion's time, s.
    duration_s : float, optional
        Non-periodic: segment length ``D``, s (default :data:`DEFAULT_SEGMENT_S` or what
        is left of the trace).
    centre : bool
        Non-periodic: shift the segment so that its position range is centred on home.
    """

    def __init__(self, motion: Motion, rate_hz: float, trials: int, *, start_s: float = 0.0,
                 duration_s: float | None = None, centre: bool = True):
        if trials < 1:
            raise MotionParameterError(f"need at least one trial, got {trials}",
                                       source="--trials")
        self.motion = motion
        self.rate_hz = float(rate_hz)
        self.dt_s = 1.0 / self.rate_hz
        self.trials = int(trials)
        self.periodic = motion.period_s is not None
        self.shift_mm = np.zeros(3)
        if self.periodic:
            period = float(motion.period_s)  # type: ignore[arg-type]
            n = round(period * self.rate_hz)
            if abs(n * self.dt_s - period) > 1e-9 * period:
                raise MotionParameterError(
                    f"the period {period:g} s must be a whole number of control samples "
                    f"({self.dt_s * 1e3:g} ms)", source="--period")
            if start_s or duration_s is not None:
                raise MotionParameterError(
                    "a periodic motion runs whole periods: give --trials, not "
                    "--start/--duration", source="--duration" if duration_s else "--start")
            self.trial_samples = n
            self.trial_s = n * self.dt_s
            self.start_s = 0.0
            self.lead_s = self.trial_s
            self.scored_s = self.trial_s
        else:
            left = None if motion.duration_s is None else motion.duration_s - start_s
            if left is not None and left <= 0:
                raise MotionParameterError(
                    f"starts at {start_s:g} s, after the end of the motion "
                    f"({motion.duration_s:g} s)", source="--start")
            if duration_s is None:
                duration_s = DEFAULT_SEGMENT_S if left is None else min(DEFAULT_SEGMENT_S, left)
            if left is not None and duration_s > left + 1e-9:
                raise MotionParameterError(
                    f"{duration_s:g} s from {start_s:g} s runs past the end of the motion "
                    f"({motion.duration_s:g} s)", source="--duration")
            if duration_s < 3.0 * REPLAY_RAMP_S:
                raise MotionParameterError(
                    f"a replay needs at least {3.0 * REPLAY_RAMP_S:g} s (ramps of "
                    f"{REPLAY_RAMP_S:g} s in and out), got {duration_s:g} s",
                    source="--duration")
            self.start_s = float(start_s)
            self.trial_samples = math.floor(duration_s * self.rate_hz + 1e-9)
            self.trial_s = self.trial_samples * self.dt_s
            t = self._segment_times()
            pos = motion.flag_at(t)[0]
            if centre:
                self.shift_mm = -0.5 * (pos.min(axis=0) + pos.max(axis=0))
            self.rest_mm = pos[0] + self.shift_mm
            distance = float(np.linalg.norm(self.rest_mm))
            self.lead_s = max(MIN_APPROACH_S, 35.0 / 16.0 * distance / APPROACH_SPEED_MM_S)
            self.lead_s = math.ceil(self.lead_s * self.rate_hz) * self.dt_s
            self.scored_s = self.trial_s - 2.0 * REPLAY_RAMP_S

    # ------------------------------------------------------------------ periodic pieces

    def _segment_times(self) -> np.ndarray:
        return self.start_s + np.arange(self.trial_samples) * self.dt_s

    def _motion_flag(self, t: np.ndarray) -> np.ndarray:
        return self.motion.flag_at(t) + self.shift_mm[None, None, :]

    def lead_in(self) -> Piece:
        """The unscored stretch from rest at home to the first trial."""
        n_lead = round(self.lead_s * self.rate_hz)
        t = np.arange(n_lead) * self.dt_s
        if self.periodic:
            w = step(t, self.lead_s)[:, :, None]
            flag = leibniz(w, self.motion.flag_at(t))
            return Piece("lead-in", 0, flag, np.zeros(n_lead, dtype=bool))
        w = step(t, self.lead_s)[:, :, None]
        flag = w * self.rest_mm[None, None, :]
        return Piece("approach", 0, flag, np.zeros(n_lead, dtype=bool))

    def trial(self, j: int) -> Piece:
        """Trial ``j`` (1-based)."""
        if self.periodic:
            t = self.lead_s + (j - 1) * self.trial_s + np.arange(self.trial_samples) * self.dt_s
            flag = self.motion.flag_at(t)
            return Piece("trial", j, flag, np.ones(self.trial_samples, dtype=bool))
        t = np.arange(self.trial_samples) * self.dt_s
        w = window(t, self.trial_s, REPLAY_RAMP_S, REPLAY_RAMP_S)[:, :, None]
        dev = self._motion_flag(self._segment_times())
        dev[0] -= self.rest_mm
        flag = leibniz(w, dev)
        flag[0] += self.rest_mm
        scored = (t >= REPLAY_RAMP_S) & (t <= self.trial_s - REPLAY_RAMP_S)
        return Piece("trial", j, flag, scored)

    def lead_out(self) -> Piece | None:
        """Periodic runs: one period back to rest at home (None for replays)."""
        if not self.periodic:
            return None
        t0 = self.lead_s + self.trials * self.trial_s
        t = np.arange(self.trial_samples) * self.dt_s
        w = step(t, self.trial_s)
        w = -w
        w[0] += 1.0
        flag = leibniz(w[:, :, None], self.motion.flag_at(t0 + t))
        return Piece("lead-out", 0, flag, np.zeros(self.trial_samples, dtype=bool))

    @property
    def simulated_s(self) -> float:
        """Total simulated time of the run, s."""
        extra = self.trial_s if self.periodic else 0.0
        return self.lead_s + self.trials * self.trial_s + extra

    def describe(self) -> str:
        """One line: what a trial is and what is scored."""
        if self.periodic:
            return (f"continuous periodic operation: lead-in of one period ({self.lead_s:g} s, "
                    f"not scored), {self.trials} trials of one period ({self.trial_s:g} s) "
                    f"each, lead-out of one period")
        return (f"{self.trials} replays of {self.trial_s:g} s from {self.start_s:g} s, "
                f"each ramped in and out over {REPLAY_RAMP_S:g} s at rest at "
                f"({', '.join(f'{v:.2f}' for v in self.rest_mm)}) mm; scored "
                f"{REPLAY_RAMP_S:g} s to {self.trial_s - REPLAY_RAMP_S:g} s of each replay; "
                f"approach {self.lead_s:g} s")
