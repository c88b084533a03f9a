"""Guard of the learning: rollback on growing error, bounds on the correction.

The random part of stick-slip cannot be learned; a learning that chases it (or a gain that
is simply too high) makes the error grow from trial to trial. The guard watches the RMS
error of every trial of one axis:

* it keeps the correction of the best trial so far (lowest RMS);
* when the RMS has grown over ``growth_trials`` consecutive trials, each time by more than
  the relative tolerance, and the last RMS exceeds the best one by the factor
  ``best_margin``, it rolls back to the best correction and multiplies the gain scale
  ``s`` by ``gain_factor`` (default: halves it); the growth count then restarts;
* when ``s`` would fall below ``min_gain_scale`` the learning of that axis is frozen at
  the best correction (``s = 0``).

The margin over the best trial matters: with ``Q < 1`` the trials can pass *below* the
limit the learning converges to (a transient undershoot) and the non-repeating error
makes the RMS jitter; without the margin the guard would roll back a healthy learning
again and again, and every halving of the gain raises the limit where ``Q < 1``. A
divergence passes any margin within a few trials.

Every action is recorded as a :class:`LearningEvent` for the run summary.

Bounds: a correction whose ``max |Delta|`` or ``max |Delta'|`` exceeds the limit is scaled
down as a whole (:func:`bound_scale`). Scaling keeps the correction and its derivatives
smooth, which clipping would not.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tumourmimic.errors import ControllerParameterError


@dataclass(frozen=True)
class GuardSettings:
    """Parameters of the guard (one set for every axis).

    Attributes
    ----------
    growth_trials : int
        Consecutive growths of the RMS error that trigger a rollback (default 2).
    growth_tolerance : float
        A trial counts as growth only if ``rms_j > (1 + tol) rms_(j-1)``; keeps the noise
        of a converged learning from triggering it.
    best_margin : float
        A rollback also needs ``rms_j > best_margin * best_rms`` (>= 1; 1 disables it).
    gain_factor : float
        Multiplier of the gain scale at a rollback, in (0, 1).
    min_gain_scale : float
        Below this gain scale the axis stops learning and keeps its best correction.
    max_abs_m : float or None, m
        Bound on ``max |Delta|``.
    max_rate_m_s : float or None, m/s
        Bound on ``max |Delta'|``.
    """

    growth_trials: int = 2
    growth_tolerance: float = 0.02
    best_margin: float = 1.5
    gain_factor: float = 0.5
    min_gain_scale: float = 1.0 / 64.0
    max_abs_m: float | None = 3e-3
    max_rate_m_s: float | None = 0.05

    def __post_init__(self) -> None:
        if self.growth_trials < 1:
            raise ControllerParameterError("guard growth_trials must be >= 1",
                                           source="ilc.guard.growth_trials")
        if not (math.isfinite(self.growth_tolerance) and self.growth_tolerance >= 0.0):
            raise ControllerParameterError("guard growth_tolerance must be >= 0",
                                           source="ilc.guard.growth_tolerance")
        if not (math.isfinite(self.best_margin) and self.best_margin >= 1.0):
            raise ControllerParameterError("guard best_margin must be >= 1",
                                           source="ilc.guard.best_margin")
        if not (0.0 < self.gain_factor < 1.0):
            raise ControllerParameterError("guard gain_factor must lie in (0, 1)",
                                           source="ilc.guard.gain_factor")
        if not (0.0 < self.min_gain_scale <= 1.0):
            raise ControllerParameterError("guard min_gain_scale must lie in (0, 1]",
                                           source="ilc.guard.min_gain_scale")
        for name in ("max_abs_m", "max_rate_m_s"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0.0):
                raise ControllerParameterError(f"guard {name} must be positive or None",
                                               source=f"ilc.guard.{name}")


@dataclass(frozen=True)
class LearningEvent:
    """Something the learner did besides a plain update, for the run summary.

    Attributes
    ----------
    trial : int
        Index of the trial whose data triggered the event.
    axis : int
        Cylinder axis index (0, 1, 2).
    action : str
        ``"rollback"``, ``"frozen"``, ``"bound"``, ``"kappa"``, ``"model"`` or ``"loaded"``.
    detail : str
        Human-readable description.
    gain_scale : float
        Gain scale after the event.
    rms_m : float, m
        RMS error of that trial (NaN where it does not apply).
    """

    trial: int
    axis: int
    action: str
    detail: str
    gain_scale: float
    rms_m: float

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        d = asdict(self)
        if not math.isfinite(d["rms_m"]):
            d["rms_m"] = None
        return d


@dataclass(frozen=True)
class GuardDecision:
    """What :meth:`Guard.observe` decided.

    Attributes
    ----------
    rollback : bool
        True: use ``correction`` (the best one) for the next trial instead of learning.
    correction : ndarray or None, shape (4, N)
        The best correction flag, when rolling back.
    gain_scale : float
        Gain scale ``s`` to use for the next update (0: frozen).
    """

    rollback: bool
    correction: NDArray[np.float64] | None
    gain_scale: float


@dataclass
class Guard:
    """Per-axis guard state (see the module docstring).

    Attributes
    ----------
    settings : GuardSettings
    axis : int
    gain_scale : float
        Current gain scale ``s``.
    best_rms_m : float, m
    best_trial : int
    best_flag : ndarray or None, shape (4, N)
        Correction flag of the best trial.
    events : list of LearningEvent
    """

    settings: GuardSettings
    axis: int = 0
    gain_scale: float = 1.0
    best_rms_m: float = math.inf
    best_trial: int = -1
    best_flag: NDArray[np.float64] | None = None
    events: list[LearningEvent] = field(default_factory=list)
    _recent: list[float] = field(default_factory=list, init=False, repr=False)

    def observe(self, trial: int, rms_m: float, applied_flag: ArrayLike) -> GuardDecision:
        """Record the RMS error of a trial and decide whether to roll back.

        Parameters
        ----------
        trial : int
            Trial index.
        rms_m : float, m
            RMS of ``e = x_ref - x_meas`` of that trial.
        applied_flag : array-like, shape (4, N)
            The correction (target flag) that produced this error.

        Returns
        -------
        GuardDecision
        """
        s = self.settings
        if rms_m < self.best_rms_m:
            self.best_rms_m = rms_m
            self.best_trial = trial
            self.best_flag = np.array(applied_flag, dtype=float, copy=True)
        self._recent.append(rms_m)
        self._recent = self._recent[-(s.growth_trials + 1):]
        if self.gain_scale == 0.0:
            return GuardDecision(False, None, 0.0)
        grew = len(self._recent) == s.growth_trials + 1 and all(
            b > (1.0 + s.growth_tolerance) * a for a, b in zip(self._recent, self._recent[1:],
                                                               strict=False))
        if not grew or rms_m <= s.best_margin * self.best_rms_m:
            return GuardDecision(False, None, self.gain_scale)
        new_scale = self.gain_scale * s.gain_factor
        frozen = new_scale < s.min_gain_scale
        self.gain_scale = 0.0 if frozen else new_scale
        growth = " -> ".join(f"{1e3 * r:.4g}" for r in self._recent)
        self._recent = []
        if frozen:
            detail = (f"RMS error grew over {s.growth_trials} trials ({growth} mm); gain scale "
                      f"would fall "
                      f"below {s.min_gain_scale:g}: learning frozen at the correction of "
                      f"trial {self.best_trial} (RMS {1e3 * self.best_rms_m:.4g} mm)")
            action = "frozen"
        else:
            detail = (f"RMS error grew over {s.growth_trials} trials ({growth} mm): rolled back "
                      f"to the correction of trial {self.best_trial} (RMS "
                      f"{1e3 * self.best_rms_m:.4g} mm), gain scale now {self.gain_scale:g}")
            action = "rollback"
        self.events.append(LearningEvent(trial, self.axis, action, detail, self.gain_scale,
                                         rms_m))
        return GuardDecision(True, self.best_flag, self.gain_scale)


def bound_scale(flag: ArrayLike, max_abs_m: float | None,
                max_rate_m_s: float | None) -> float:
    """Factor in (0, 1] that brings a correction flag inside the bounds.

    Parameters
    ----------
    flag : array-like, shape (4, N, ...)
        Correction flag (m, m/s, ...).
    max_abs_m : float or None, m
        Bound on ``max |Delta|``.
    max_rate_m_s : float or None, m/s
        Bound on ``max |Delta'|``.

    Returns
    -------
    float
        ``min(1, max_abs / max|Delta|, max_rate / max|Delta'|)``.
    """
    flag = np.asarray(flag, dtype=float)
    scale = 1.0
    peak = float(np.max(np.abs(flag[0]))) if flag[0].size else 0.0
    if max_abs_m is not None and peak > max_abs_m:
        scale = min(scale, max_abs_m / peak)
    rate = float(np.max(np.abs(flag[1]))) if flag[1].size else 0.0
    if max_rate_m_s is not None and rate > max_rate_m_s:
        scale = min(scale, max_rate_m_s / rate)
    return scale
