r"""Guard of the learning: rollback on a significant growth of the error, correction bounds.

The random part of stick-slip cannot be learned; a learning that chases it (or a gain that
is simply too high) makes the error grow from trial to trial. The guard watches the RMS
error of every trial of one axis and acts when that error has grown by more than the
trial-to-trial scatter can explain.

Why a statistical test
----------------------
On the rig the RMS of one trial scatters a lot around its level: chaotic stick-slip moves
the per-axis RMS by a relative standard deviation of 3-14 % from one period to the next
(measured on the twin, ILC off, both motions, seeds 0-3: ``sd(ln rms)`` 0.03-0.13 per
cylinder axis, the lag-1 correlation within +-0.3, i.e. close to independent). A rule on
single values ("two growths by more than 2 % and 1.5 x the best trial") is then met by
the noise alone: the best of 30 trials lies about two standard deviations below the level,
and two successive rises happen in one trial of six, so such a rule rolls back healthy
learnings 1-4 times per 30-trial run. A gain that is really too high, in contrast, makes
the error grow geometrically, ``rms_j ~ rho^j`` with ``rho > 1``: a straight line in ``ln rms``.

The test
--------
Work on ``x_j = ln rms_j`` (a relative scale: the scatter is a fixed fraction of the
level, whatever the level). The model under "healthy" is ``x_j = m_j + n_j``: a slowly
varying level ``m_j`` (falling while the learning converges, then flat) and independent
scatter ``n_j`` of standard deviation ``sigma``.

1. *Scatter, estimated online* from every trial seen, robustly, from the second
   differences ``d_j = x_j - 2 x_(j-1) + x_(j-2)``: they cancel any level that is locally
   a straight line (the learning's decay, a divergence's growth), have variance
   ``6 sigma^2`` for independent scatter, and their median ignores the few large ones at
   the kinks (the end of the transient, a rollback):

   .. math::

       \hat\sigma_d = \frac{1.4826\,\operatorname{median}_j |d_j|}{\sqrt 6}, \qquad
       \hat\sigma^2 = \frac{n_0 \sigma_0^2 + n \hat\sigma_d^2}{n_0 + n},

   pooled with a prior ``sigma_0`` worth ``n_0`` trials (:attr:`GuardSettings.noise_prior`,
   :attr:`GuardSettings.noise_prior_trials`) so that the first few trials have a scale,
   and never below :attr:`GuardSettings.noise_floor` (a noise-free simulation).
2. *Trend* over the last trials: the least-squares slope ``beta`` of ``x`` over the
   ``n`` trials from ``j0 = max(j - window_trials + 1, first trial after the last
   rollback)`` to ``j``, ``n >= growth_trials + 1``. With independent scatter its
   standard error is ``sigma / sqrt(S_xx)``, ``S_xx = sum (i - i_mean)^2``, so

   .. math::

       t_j = \frac{\hat\beta\,\sqrt{S_{xx}}}{\hat\sigma}

   is standard normal when the level is flat. The guard acts when ``t_j > z``
   (:attr:`GuardSettings.alarm_z`, default 4: one-sided ``P = 3.2e-5`` per trial and
   axis for a known ``sigma``), *and* the error rose on each of the last
   ``growth_trials`` trials, *and* the fitted level
   at ``j``, ``exp(x_mean + beta (j - i_mean))``, exceeds ``best_margin`` times the best
   RMS (the growth must matter, not only be significant; with ``Q < 1`` a learning may
   pass *below* its limit and settle back onto it, a rise no rollback should undo).
   The window does not start at the best trial: that trial is a selected low value, and
   a slope measured from it is biased upwards (it triples the false alarms).

False alarms: for a flat level, Gaussian scatter and a known ``sigma`` the conditions
together happen in fewer than ``3.2e-5`` of the trials. The estimated ``sigma`` is the
weak point: from a few second differences it comes out low often enough to dominate the
rate. Simulated (flat level, Gaussian ``ln rms``, 30 trials, this test with its
defaults): runs with any action 0 % at ``sigma = 0.05``, about 0.5-1 % at ``0.10`` and
4-5 % at ``0.15`` (the noisiest axis measured, LR, is at 0.13), per axis;
``tests/learning/test_learning_guard.py`` bounds them. Detection, same simulation: a
divergence of ``rho = 1.4`` per trial from the first trial is caught on the third
(``t ~ ln 1.4 sqrt 2 / sigma_0 ~ 9``), one of ``rho = 1.1`` starting after a flat
stretch after a median of 6 trials at ``sigma = 0.1``, one of ``rho = 1.05`` after 8-10
at ``sigma = 0.05``.

The action: roll back to the correction of the best trial (lowest RMS) and multiply the
gain scale ``s`` by ``gain_factor`` (default: halve it); the window then restarts. When
``s`` would fall below ``min_gain_scale`` the learning of that axis is frozen at the best
correction (``s = 0``). Every action is recorded as a :class:`LearningEvent` for the run
summary, with the statistic that triggered it.

Bounds: a correction whose ``max |Delta|`` or ``max |Delta'|`` exceeds the limit is scaled
down as a whole (:func:`bound_scale`). Scaling keeps the correction and its derivatives
smooth, which clipping would not.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tumourmimic.errors import ControllerParameterError
from tumourmimic.io.toml_schema import Range

#: Metadata key of a :class:`GuardSettings` field: its allowed values (and whether None is).
_ALLOWED = "allowed"
_POSITIVE = Range(0.0, math.inf, low_open=True, high_open=True)


def _allowed(default: float | None, allowed: Range, *, or_none: bool = False) -> Any:
    """A settings field with its default and the values it allows (None too: ``or_none``)."""
    return field(default=default, metadata={_ALLOWED: (allowed, or_none)})


@dataclass(frozen=True)
class GuardSettings:
    """Parameters of the guard (one set for every axis).

    Attributes
    ----------
    growth_trials : int
        Trials over which the RMS must have risen (each one above the one before), and
        the trend window is at least ``growth_trials + 1`` trials long (default 2).
    window_trials : int
        Longest trend window, trials (default 6): long enough to see a slow growth
        through the scatter, short enough to follow a divergence that starts late.
    alarm_z : float
        Threshold on the trend statistic ``t`` (standard normal for a flat level and a
        known scatter); default 4, one-sided probability 3.2e-5 per trial and axis (the
        estimated scatter makes the real rate higher, see the module docstring).
    noise_prior : float
        Prior ``sigma_0`` of the relative trial-to-trial scatter of the RMS
        (standard deviation of ``ln rms``); default 0.05, the middle of the measured
        0.03-0.13.
    noise_prior_trials : float
        Weight ``n_0`` of the prior, in trials (> 0).
    noise_floor : float
        Smallest scatter used (> 0): keeps a noise-free simulation from making a tiny
        rise significant.
    best_margin : float
        An action also needs the fitted level to exceed ``best_margin * best_rms``
        (>= 1; 1 disables it).
    gain_factor : float
        Multiplier of the gain scale at a rollback, in (0, 1).
    min_gain_scale : float
        Below this gain scale the axis stops learning and keeps its best correction.
    max_abs_m : float or None, m
        Bound on ``max |Delta|``.
    max_rate_m_s : float or None, m/s
        Bound on ``max |Delta'|``.
    """

    growth_trials: int = _allowed(2, Range(1, math.inf, high_open=True))
    #: Its lower bound depends on ``growth_trials``: checked in ``__post_init__``.
    window_trials: int = 6
    alarm_z: float = _allowed(4.0, _POSITIVE)
    noise_prior: float = _allowed(0.05, _POSITIVE)
    noise_prior_trials: float = _allowed(2.0, _POSITIVE)
    noise_floor: float = _allowed(0.01, _POSITIVE)
    best_margin: float = _allowed(1.5, Range(1.0, math.inf, high_open=True))
    gain_factor: float = _allowed(0.5, Range(0.0, 1.0, low_open=True, high_open=True))
    min_gain_scale: float = _allowed(1.0 / 64.0, Range(0.0, 1.0, low_open=True))
    max_abs_m: float | None = _allowed(3e-3, _POSITIVE, or_none=True)
    max_rate_m_s: float | None = _allowed(0.05, _POSITIVE, or_none=True)

    def __post_init__(self) -> None:
        for f in fields(self):
            if _ALLOWED not in f.metadata:
                continue
            allowed, or_none = f.metadata[_ALLOWED]
            value = getattr(self, f.name)
            if value is None and or_none:
                continue
            # a bool is an int to Python, never a setting here
            if (isinstance(value, bool) or not isinstance(value, int | float)
                    or value not in allowed):
                raise ControllerParameterError(
                    f"guard {f.name} must lie in {allowed}{' or be None' if or_none else ''}, "
                    f"got {value!r}", source=f"ilc.guard.{f.name}")
        for name in ("growth_trials", "window_trials"):  # counts of trials
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise ControllerParameterError(
                    f"guard {name} must be a whole number of trials, got {value!r}",
                    source=f"ilc.guard.{name}")
        if self.window_trials < self.growth_trials + 1:
            raise ControllerParameterError("guard window_trials must be >= growth_trials + 1",
                                           source="ilc.guard.window_trials")


def scatter_estimate(log_rms: ArrayLike, prior: float, prior_trials: float,
                     floor: float) -> float:
    r"""Relative trial-to-trial scatter ``sigma`` of the RMS from the trials seen.

    .. math::

        \hat\sigma_d = \frac{1.4826\,\operatorname{median}|x_j - 2x_{j-1} + x_{j-2}|}
        {\sqrt 6},\qquad
        \hat\sigma = \max\left(\sigma_{min},
        \sqrt{\frac{n_0 \sigma_0^2 + n \hat\sigma_d^2}{n_0 + n}}\right)

    (``n`` second differences; 1.4826 makes the median absolute value a standard
    deviation for Gaussian data). Second differences cancel a level that is locally
    linear in the trial index, so a converging or diverging learning does not inflate it.

    Parameters
    ----------
    log_rms : array-like, shape (J,)
        ``ln rms`` of the trials seen, in order.
    prior, prior_trials, floor : float
        ``sigma_0``, ``n_0`` and ``sigma_min``.

    Returns
    -------
    float
    """
    x = np.asarray(log_rms, dtype=float)
    d2 = np.diff(x, 2) if x.size >= 3 else np.zeros(0)
    n = d2.size
    var = prior_trials * prior**2
    if n:
        var += n * (1.4826 * float(np.median(np.abs(d2)))) ** 2 / 6.0
    return max(floor, math.sqrt(var / (prior_trials + n)))


@dataclass(frozen=True)
class TrendTest:
    """Result of :func:`trend_test` over the trend window.

    Attributes
    ----------
    slope : float
        Least-squares slope ``beta`` of ``ln rms`` per trial.
    t : float
        ``beta sqrt(S_xx) / sigma``.
    level : float
        Fitted ``ln rms`` at the last trial of the window.
    sigma : float
        Scatter used.
    """

    slope: float
    t: float
    level: float
    sigma: float


def trend_test(log_rms: ArrayLike, sigma: float) -> TrendTest:
    r"""Least-squares trend of ``ln rms`` over a window and its standard score.

    .. math::

        \hat\beta = \frac{\sum_i (i - \bar i)(x_i - \bar x)}{S_{xx}},\quad
        S_{xx} = \sum_i (i - \bar i)^2,\quad t = \frac{\hat\beta \sqrt{S_{xx}}}{\sigma}.

    Parameters
    ----------
    log_rms : array-like, shape (n,), n >= 2
        ``ln rms`` of consecutive trials.
    sigma : float
        Scatter of one value (> 0).
    """
    x = np.asarray(log_rms, dtype=float)
    i = np.arange(x.size, dtype=float)
    di = i - i.mean()
    sxx = float(di @ di)
    slope = float(di @ (x - x.mean())) / sxx
    level = float(x.mean()) + slope * float(di[-1])
    return TrendTest(slope, slope * math.sqrt(sxx) / sigma, level, sigma)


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
    _trials: list[int] = field(default_factory=list, init=False, repr=False)
    _log_rms: list[float] = field(default_factory=list, init=False, repr=False)
    _restart: int = field(default=0, init=False, repr=False)

    @property
    def scatter(self) -> float:
        """Current estimate of the relative scatter ``sigma`` (:func:`scatter_estimate`)."""
        s = self.settings
        return scatter_estimate(self._log_rms, s.noise_prior, s.noise_prior_trials,
                                s.noise_floor)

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
        self._trials.append(trial)
        # an exactly zero error carries no scale; keep the logarithm finite
        self._log_rms.append(math.log(max(rms_m, 1e-300)))
        if self.gain_scale == 0.0:
            return GuardDecision(False, None, 0.0)
        # the window: the last window_trials trials since the last restart
        k = len(self._trials) - 1
        k0 = max(self._restart, k - s.window_trials + 1)
        window = self._log_rms[k0:]
        if len(window) < s.growth_trials + 1:
            return GuardDecision(False, None, self.gain_scale)
        rose = all(b > a for a, b in zip(window[-s.growth_trials - 1:-1],
                                         window[-s.growth_trials:], strict=True))
        if not rose:
            return GuardDecision(False, None, self.gain_scale)
        test = trend_test(window, self.scatter)
        if test.t <= s.alarm_z or math.exp(test.level) <= s.best_margin * self.best_rms_m:
            return GuardDecision(False, None, self.gain_scale)
        new_scale = self.gain_scale * s.gain_factor
        frozen = new_scale < s.min_gain_scale
        self.gain_scale = 0.0 if frozen else new_scale
        growth = " -> ".join(f"{1e3 * math.exp(v):.4g}" for v in window)
        why = (f"RMS error grew over trials {self._trials[k0]}-{trial} ({growth} mm: "
               f"{100.0 * math.expm1(test.slope):+.3g} % per trial, {test.t:.3g} x its "
               f"standard error at a scatter of {100.0 * test.sigma:.3g} %)")
        self._restart = len(self._trials)
        if frozen:
            detail = (f"{why}; gain scale would fall below {s.min_gain_scale:g}: learning "
                      f"frozen at the correction of trial {self.best_trial} (RMS "
                      f"{1e3 * self.best_rms_m:.4g} mm)")
            action = "frozen"
        else:
            detail = (f"{why}: rolled back to the correction of trial {self.best_trial} (RMS "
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
