"""Trial bookkeeping: a learner per cylinder axis and one for all three.

The learner sees only what the controller measures. Per trial and per cylinder axis it
takes the reference ``x_ref`` (N,) and the measured position ``x_meas`` (N,) (m, the
cylinder coordinate as the controller reconstructs it from its sensors) and returns the
correction *flag* for a later trial, ``flag[m] = d^m Delta / dt^m``, ``m = 0..3``
(m, m/s, m/s^2, m/s^3), to be added to the reference flag:
``x_d^(m) = x_ref^(m) + Delta^(m)``.

How a runner drives it
----------------------
Periodic motion in continuous operation (a trial is one period of ``N`` samples,
``N dt`` equal to the breathing period, the rig never stops)::

    learner = ILCLearner(N, dt, ILCSettings(algorithm="heuristic", periodic=True))
    for j in range(n_trials):
        flag = learner.flag_for_trial(j)                 # (4, N, 3); zeros at first
        x_meas = run_one_period(x_ref_flag + flag)       # plant state carries over
        learner.update(j, x_ref_flag[0], x_meas)         # between two periods

``update(j, ...)`` returns the flag of period ``j + latency`` as well. With
``latency=2`` (the update is computed while period ``j + 1`` already runs) the loop is
the same: period ``j + 1`` takes ``flag_for_trial(j + 1)``, which the update of period
``j`` does not change.

Every new correction is exactly periodic, but it differs from the old one at ``t = 0``.
The flag handed out for a period therefore blends from the old correction to the new one
over its first ``blend_s`` seconds (C^3 step, :func:`~tumourmimic.learning.filters.blend_flags`),
so value, velocity, acceleration and jerk of ``x_d`` are continuous across every period
boundary. The learning law then works on the correction that was *really applied* in the
period (blend included), so the error it sees and the correction it updates belong
together; the fixed point is the one without blending.

Trace replays (a trial is one replay of the chosen segment, each from rest)::

    learner = ILCLearner(N, dt, ILCSettings(algorithm="norm-optimal", periodic=False))
    for j in range(n_replays):
        flag = learner.flag_for_trial(j)
        x_meas = replay(x_ref_flag + flag)
        learner.update(j, x_ref_flag[0], x_meas)

The non-periodic correction fades in from zero (C^3) over ``fade_in_s``, so a replay
starts on the reference itself; give the replay a lead-in at rest of that length.

Unless given, the heuristic's lead ``kappa`` and the norm-optimal law's lifted model are
found from the data: on the first update from that trial's ``x_d -> x_meas``, refined once
on the first update after the correction changed, from the *changes* between the two
trials (free of the repeating disturbance). The summary lists them as events.

Afterwards: ``learner.summary()`` (JSON-ready: per-trial RMS per axis, kappa, gain scales,
guard events) and ``learner.best_flag()`` for :func:`tumourmimic.learning.storage.save_correction`.
A later session calls ``learner.load_correction(stored.flag)`` before its first trial. In
continuous operation period 0 then blends the stored correction in from zero; do not
learn from that period (start the updates with period 1), it carries the blend-in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tumourmimic.errors import ControllerParameterError
from tumourmimic.learning.filters import (
    N_FLAG,
    QFilter,
    blend_flags,
    correction_flag,
    default_knot_spacing,
    fade_flag,
    periodic_flag,
    spline_flag,
)
from tumourmimic.learning.guard import Guard, GuardSettings, LearningEvent, bound_scale
from tumourmimic.learning.heuristic import HeuristicILC, estimate_delay
from tumourmimic.learning.lifted import LiftedModel, identify_fir
from tumourmimic.learning.norm_optimal import NormOptimalILC, NormOptimalWeights
from tumourmimic.learning.schedule import GainSchedule

ALGORITHMS = ("heuristic", "norm-optimal")

RIG_Q_CUTOFFS_HZ = (8.0, 5.0, 8.0)
"""Default Q cutoffs (Hz) per cylinder axis (AP, LR, CC): where the error repeats.

Measured on the twin (cascaded controller with the LuGre friction observer on cylinders 1
and 2, accuracy profile, ILC off, default motion, mismatch seeds 0-3, periods 3-30 of a
30-period run): per DFT bin ``k`` of the measured cylinder error the repeating power
``R_k = |mean_j E_jk|^2 - V_k / J`` and the non-repeating power ``V_k`` (the variance over
the periods ``j``). A bin is worth learning when ``R_k`` exceeds the non-repeating power
the correction picks up; with the Kalman gain schedule that is ``V_k / (j + 1)`` after
``j`` updates, about ``V_k / 8`` by the 8th trial. ``R / V`` per band, seeds pooled:

=========  ===========  ===========  ===========
band, Hz   cyl. 1 (AP)  cyl. 2 (LR)  cyl. 3 (CC)
=========  ===========  ===========  ===========
3-4        1.85         0.47         0.48
4-5        0.61         0.13         0.22
5-6        0.61         0.04         0.25
6-8        0.16         0.06         0.17
8-10       0.05         0.01         0.09
=========  ===========  ===========  ===========

so ``R / V`` falls below 1/8 at about 8 Hz on cylinder 1, 5 Hz on cylinder 2 and 8-9 Hz on
cylinder 3, and the -6 dB points of the zero-phase Q sit there. The friction observer
removes about half of the non-repeating error below 3 Hz on cylinders 1 and 2; without
it (same method) the crossings are at 2.5, 1.5 and 8 Hz. On the faster motion (2.5 s,
2/5/16 mm) the band reaches higher (about 12, 8 and 13 Hz): these cutoffs are on the safe
side for it. Chaos-free replay of the recorded ILC-off trials through the learner
(``x_meas + G Delta`` with the identified FIR models), mean RMS of trials 8-10 over ILC
off, seeds 0-3: 0.981 with these cutoffs against 0.991 with (2.5, 1.5, 8) on the default
motion, 0.968 against 0.987 on the faster one, lower on every seed, both laws.
"""


@dataclass(frozen=True)
class ILCSettings:
    """Settings of the learning (one set for all axes unless given per axis).

    Attributes
    ----------
    algorithm : {"heuristic", "norm-optimal"}
    periodic : bool
        Trials are periods of a periodic motion in continuous operation (True) or
        replays of a non-periodic trace from rest (False).
    q_cutoff_hz : float or tuple of float, Hz
        -3 dB frequency of one pass of the Butterworth Q filter (-6 dB zero-phase), one
        value for every axis or one per cylinder axis. Keep it inside the band where the
        error repeats (default :data:`RIG_Q_CUTOFFS_HZ`, measured on the twin).
    q_order : int
        Order of one pass of Q.
    q_padtype : {"even", "odd"}
        Reflection padding of Q for non-periodic trials ("even" keeps the filter's
        matrix norm near 1, see :class:`~tumourmimic.learning.filters.QFilter`).
    gamma : float
        Learning gain of the heuristic law; with the Kalman schedule the gain of the first
        update ``g_0`` (prior ``pi_0 = g_0 / (1 - g_0) = 1``: repeating and non-repeating
        error taken as equally large before any trial), falling as ``1 / (j + 1/gamma)``.
    kappa : int or None, samples
        Phase lead of the heuristic law; None: estimated on the first update from the
        cross-correlation of the applied ``x_d`` with ``x_meas``
        (:func:`~tumourmimic.learning.heuristic.estimate_delay`), then refined once on the
        second update from the cross-correlation of the *changes* of ``x_d`` and
        ``x_meas`` between the two trials (free of the repeating disturbance).
    max_delay_s : float, s
        Largest delay the automatic kappa may find.
    weights : NormOptimalWeights
        Weights of the norm-optimal law.
    fir_memory_s : float, s
        Memory of the FIR model identified when the norm-optimal law has no model given:
        on the first update from the trial's ``x_d -> x_meas``, then once more on the first
        update after the correction changed, from the *changes* of ``x_d`` and ``x_meas``
        (free of the repeating disturbance, see :func:`~tumourmimic.learning.lifted.identify_fir`).
    latency : {1, 2}
        1: the update of trial j is applied in trial j + 1 (computed between periods).
        2: applied in trial j + 2 (computed while trial j + 1 runs); the law then learns
        ``Delta^(j+2) = Q(Delta^(j) + ...)`` from the correction that produced ``e^(j)``,
        i.e. two interleaved learning sequences with the same convergence condition.
    blend_s : float, s
        Periodic trials: length of the C^3 blend from the old to the new correction at
        the start of a period (0: switch at the boundary).
    fade_in_s : float, s
        Non-periodic trials: length of the C^3 fade-in of the correction from zero at the
        start (0: none). The error inside it is only partly learned, so give the replay a
        lead-in at rest of about this length.
    fade_out_s : float, s
        Non-periodic trials: length of a C^3 fade-out to zero at the end (0: none; the
        correction then ends on its learned value, which the runner holds).
    knot_spacing_s : float or None, s
        Knot spacing of the quintic smoothing spline of non-periodic corrections
        (default :func:`~tumourmimic.learning.filters.default_knot_spacing`).
    guard : GuardSettings
    schedule : GainSchedule
        How the gain falls over the trials (:mod:`~tumourmimic.learning.schedule`): the
        Kalman gain of an averaging estimate of the repeating error by default, so that
        the non-repeating error the correction picks up falls as ``1/j``.
    """

    algorithm: Literal["heuristic", "norm-optimal"] = "heuristic"
    periodic: bool = True
    q_cutoff_hz: float | tuple[float, ...] = RIG_Q_CUTOFFS_HZ
    q_order: int = 4
    q_padtype: Literal["even", "odd"] = "even"
    gamma: float = 0.5
    kappa: int | None = None
    max_delay_s: float = 0.25
    weights: NormOptimalWeights = field(default_factory=NormOptimalWeights)
    fir_memory_s: float = 0.25
    latency: int = 1
    blend_s: float = 0.5
    fade_in_s: float = 0.25
    fade_out_s: float = 0.0
    knot_spacing_s: float | None = None
    guard: GuardSettings = field(default_factory=GuardSettings)
    schedule: GainSchedule = field(default_factory=GainSchedule)

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ControllerParameterError(
                f"unknown ILC algorithm {self.algorithm!r}; use one of {', '.join(ALGORITHMS)}",
                source="ilc.algorithm")
        if not (math.isfinite(self.gamma) and self.gamma > 0.0):
            raise ControllerParameterError(f"learning gain must be positive, got {self.gamma!r}",
                                           source="ilc.gamma")
        if self.kappa is not None and self.kappa < 0:
            raise ControllerParameterError(f"phase lead must be >= 0 samples, got {self.kappa}",
                                           source="ilc.kappa")
        if self.latency not in (1, 2):
            raise ControllerParameterError(f"latency must be 1 or 2 trials, got {self.latency}",
                                           source="ilc.latency")
        for name in ("max_delay_s", "fir_memory_s"):
            if not getattr(self, name) > 0.0:
                raise ControllerParameterError(f"{name} must be positive",
                                               source=f"ilc.{name}")
        for name in ("blend_s", "fade_in_s", "fade_out_s"):
            if not getattr(self, name) >= 0.0:
                raise ControllerParameterError(f"{name} must be >= 0", source=f"ilc.{name}")
        if self.knot_spacing_s is not None and not self.knot_spacing_s > 0.0:
            raise ControllerParameterError("knot_spacing_s must be positive",
                                           source="ilc.knot_spacing_s")
        cutoffs = (self.q_cutoff_hz if isinstance(self.q_cutoff_hz, tuple)
                   else (self.q_cutoff_hz,))
        if not cutoffs or not all(isinstance(c, int | float) and c > 0.0 for c in cutoffs):
            raise ControllerParameterError(
                f"Q-filter cutoff must be a positive number or a tuple of them per axis, got "
                f"{self.q_cutoff_hz!r}", source="ilc.q_cutoff_hz")

    def cutoff_hz(self, axis: int) -> float:
        """Q cutoff (Hz) of cylinder axis ``axis`` (the one value, or the axis' entry)."""
        if isinstance(self.q_cutoff_hz, tuple):
            if not 0 <= axis < len(self.q_cutoff_hz):
                raise ControllerParameterError(
                    f"no Q-filter cutoff for axis {axis}: {len(self.q_cutoff_hz)} given",
                    source="ilc.q_cutoff_hz")
            return float(self.q_cutoff_hz[axis])
        return float(self.q_cutoff_hz)

    @property
    def first_gain(self) -> float:
        """In-band gain ``g_0`` of the first update (the prior of the gain schedule).

        Heuristic: ``gamma``. Norm-optimal: ``w_e / (w_e + w_d + w_s)``, the step of the law
        in a bin where ``|G| = 1``.
        """
        if self.algorithm == "heuristic":
            return self.gamma
        w = self.weights
        return w.error / (w.error + w.change + w.correction)


class AxisLearner:
    """Learning of one cylinder axis.

    Parameters
    ----------
    n_samples : int
        Samples per trial ``N``.
    dt : float, s
        Sample time of the trial data.
    settings : ILCSettings
    axis : int
        Axis index, for events.
    model : LiftedModel, optional
        Lifted model for the norm-optimal law; identified from the first trial if None.
    """

    def __init__(self, n_samples: int, dt: float, settings: ILCSettings, *, axis: int = 0,
                 model: LiftedModel | None = None) -> None:
        if n_samples < 8:
            raise ControllerParameterError(f"a trial needs at least 8 samples, got {n_samples}",
                                           source="ilc.n_samples")
        self.n_samples = int(n_samples)
        self.dt = float(dt)
        self.settings = settings
        self.axis = axis
        self.q_cutoff_hz = settings.cutoff_hz(axis)
        self.q = QFilter(self.dt, self.q_cutoff_hz, settings.q_order, settings.periodic,
                         settings.q_padtype)
        self.knot_spacing_s = (settings.knot_spacing_s if settings.knot_spacing_s is not None
                               else default_knot_spacing(self.q_cutoff_hz))
        if model is not None and not math.isclose(model.dt, self.dt, rel_tol=1e-9):
            raise ControllerParameterError(
                f"lifted model sample time {model.dt:g} s differs from the trial's {self.dt:g} s",
                source="ilc.model")
        self.model = model
        self.kappa: int | None = settings.kappa
        self.guard = Guard(settings.guard, axis=axis)
        self.rms_history: list[tuple[int, float]] = []
        self._events: list[LearningEvent] = []
        self._initial = np.zeros((N_FLAG, self.n_samples))
        self._targets: list[tuple[int, NDArray[np.float64]]] = []
        self._blend_cache: tuple[NDArray[np.float64], NDArray[np.float64],
                                 NDArray[np.float64]] | None = None
        self._last_trial: int | None = None
        self._law: HeuristicILC | NormOptimalILC | None = None
        self._refine_kappa: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._refine_model: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._hold_updates = 0
        # learning updates made so far: j of the gain schedule (None: started converged)
        self.updates: int | None = 0

    # -- shaping -------------------------------------------------------------------------

    def shape(self, raw: ArrayLike) -> NDArray[np.float64]:
        """Q filter and smoothing of a raw next correction; returns its flag.

        Periodic: ``Q`` (circular) then spectral derivatives. Non-periodic: ``Q`` (padded),
        quintic least-squares spline, fade-in (and fade-out). Linear in ``raw``.

        Parameters
        ----------
        raw : array-like, shape (N, ...), m
            ``Delta^(j) + increment``; trailing axes are treated independently.

        Returns
        -------
        flag : ndarray, shape (4, N, ...)
        """
        filtered = self.q(raw)
        if self.settings.periodic:
            return periodic_flag(filtered, self.dt, N_FLAG - 1)
        flag = spline_flag(filtered, self.dt, self.knot_spacing_s, n_derivatives=N_FLAG - 1)
        return fade_flag(flag, self.dt, self.settings.fade_in_s, self.settings.fade_out_s)

    # -- what runs in a trial --------------------------------------------------------------

    def target_for_trial(self, trial: int) -> NDArray[np.float64]:
        """Correction flag (4, N) the learning wants in ``trial`` (before any blend)."""
        current = self._initial
        for start, flag in self._targets:
            if start <= trial:
                current = flag
        return current

    def latest_target(self) -> NDArray[np.float64]:
        """The most recent correction flag (4, N) the learning has issued (or the initial)."""
        return self._targets[-1][1] if self._targets else self._initial

    def flag_for_trial(self, trial: int) -> NDArray[np.float64]:
        """Correction flag (4, N) to apply in ``trial`` (blended at the period start).

        The blend of a trial is asked for twice (by the runner when the trial starts and
        by :meth:`update` after it), so the last one is kept, keyed by the two targets it
        was made from; a fresh copy is returned each time.
        """
        cur = self.target_for_trial(trial)
        if not self.settings.periodic:
            return cur.copy()
        prev = self.target_for_trial(trial - 1)
        if prev is cur:
            return cur.copy()
        cached = self._blend_cache
        if cached is not None and cached[0] is prev and cached[1] is cur:
            return cached[2].copy()
        blended = blend_flags(prev, cur, self.dt, self.settings.blend_s)
        self._blend_cache = (prev, cur, blended)
        return blended.copy()

    @property
    def events(self) -> list[LearningEvent]:
        """Guard and learning events of this axis, in trial order."""
        return sorted(self._events + self.guard.events, key=lambda ev: ev.trial)

    @property
    def gain_scale(self) -> float:
        """Current gain scale of the guard (1: nominal, 0: frozen)."""
        return self.guard.gain_scale

    @property
    def schedule_factor(self) -> float:
        """Factor ``c_j`` of the gain schedule on the next update (1 at the first)."""
        return self.settings.schedule.factor(self.settings.first_gain, self.updates)

    @property
    def learning_gain(self) -> float:
        """In-band gain of the next update: ``s c_j g_0`` (guard scale, schedule, law)."""
        return self.gain_scale * self.schedule_factor * self.settings.first_gain

    def load(self, correction: ArrayLike, start_trial: int = 0, *,
             learned_trials: int | None = None) -> None:
        """Start from a stored correction: a flag (4, N) or a correction (N,) in m.

        The correction takes effect from trial ``start_trial`` on. Before it no correction
        is in effect, so in periodic operation the first period blends it in from zero
        (no step if the rig was already moving without it); a non-periodic correction
        starts at zero anyway (fade-in).

        ``learned_trials`` is the number of updates the stored correction was learned in:
        the gain schedule goes on from there. None (default): it is taken as converged and
        the learning goes on at the schedule's steady gain, so a good stored correction is
        not stirred up again by the large first gains.
        """
        c = np.asarray(correction, dtype=float)
        if c.shape == (self.n_samples,):
            c = correction_flag(c, self.dt, periodic=self.settings.periodic,
                                knot_spacing_s=self.knot_spacing_s)
            if not self.settings.periodic:
                c = fade_flag(c, self.dt, self.settings.fade_in_s, self.settings.fade_out_s)
        if c.shape != (N_FLAG, self.n_samples):
            raise ValueError(f"correction must have shape ({self.n_samples},) or "
                             f"({N_FLAG}, {self.n_samples}), got {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("correction contains non-finite values")
        if self._last_trial is not None:
            raise ValueError("load a correction before the first update")
        self._targets = [(start_trial, c.copy())]
        self.updates = learned_trials
        self._events.append(LearningEvent(start_trial, self.axis, "loaded",
                                          "started from a stored correction", self.gain_scale,
                                          math.nan))

    # -- learning -------------------------------------------------------------------------

    def _ensure_law(self, trial: int, u: NDArray[np.float64],
                    y: NDArray[np.float64]) -> HeuristicILC | NormOptimalILC:
        s = self.settings
        if self._law is not None:
            if self._refine_kappa is not None and isinstance(self._law, HeuristicILC):
                self._law = self._refined_lead(trial, u, y)
            elif self._refine_model is not None and isinstance(self._law, NormOptimalILC):
                self._law = self._refined_model(trial, u, y, self._law)
            return self._law
        if s.algorithm == "heuristic":
            if self.kappa is None:
                est = estimate_delay(u, y, self.dt, periodic=s.periodic,
                                     max_delay_s=s.max_delay_s)
                self.kappa = est.samples
                self._refine_kappa = (u.copy(), y.copy())
                self._events.append(LearningEvent(
                    trial, self.axis, "kappa",
                    f"phase lead {est.samples} samples ({1e3 * est.seconds:.3g} ms, "
                    f"correlation {est.correlation:.3f}) from the trial's x_d -> x_meas",
                    self.gain_scale, math.nan))
            self._law = HeuristicILC(s.gamma, int(self.kappa), s.periodic)
        else:
            if self.model is None:
                self._refine_model = (u.copy(), y.copy())
                try:
                    fit = identify_fir(u, y, self.dt, memory_s=s.fir_memory_s,
                                       periodic=s.periodic)
                except ControllerParameterError:
                    # An axis that does not move carries no information about its loop;
                    # a unit model (the loop follows x_d) stands in until the correction
                    # itself has moved the axis and the change can be identified.
                    self.model = LiftedModel(np.ones(1), self.dt)
                    detail = ("the trial did not move the axis: unit model used until the "
                              "correction changes")
                else:
                    self.model = fit.model
                    detail = (f"FIR model of {fit.model.n_taps} taps identified from the "
                              f"trial's x_d -> x_meas (fit {fit.fit_percent:.1f} %, DC gain "
                              f"{fit.model.dc_gain:.3f})")
                self._events.append(LearningEvent(trial, self.axis, "model", detail,
                                                  self.gain_scale, math.nan))
            self._law = NormOptimalILC(self.model, self.n_samples, s.weights,
                                       periodic=s.periodic)
        return self._law

    def _refined_lead(self, trial: int, u: NDArray[np.float64],
                      y: NDArray[np.float64]) -> HeuristicILC:
        """Re-estimate kappa from the change between the first two learned-from trials.

        ``x_d`` and ``x_meas`` of one trial also carry the repeating disturbance, and
        friction that reverses with the velocity looks like extra lag. The differences
        ``u = x_d^(j) - x_d^(j0)``, ``y = x_meas^(j) - x_meas^(j0)`` contain only the
        loop's response to the first correction, inside the Q band where the lead matters.
        """
        assert self._refine_kappa is not None
        u0, y0 = self._refine_kappa
        du, dy = u - u0, y - y0
        s = self.settings
        if not np.any(du):
            # Nothing changed yet (latency 2): try again on the next update.
            return HeuristicILC(s.gamma, int(self.kappa or 0), s.periodic)
        self._refine_kappa = None
        est = estimate_delay(du, dy, self.dt, periodic=s.periodic, max_delay_s=s.max_delay_s)
        if est.correlation >= 0.5:
            self.kappa = est.samples
            self._events.append(LearningEvent(
                trial, self.axis, "kappa",
                f"phase lead refined to {est.samples} samples ({1e3 * est.seconds:.3g} ms, "
                f"correlation {est.correlation:.3f}) from the change of x_d and x_meas "
                "between two trials", self.gain_scale, math.nan))
        return HeuristicILC(s.gamma, int(self.kappa or 0), s.periodic)

    def _refined_model(self, trial: int, u: NDArray[np.float64], y: NDArray[np.float64],
                       law: NormOptimalILC) -> NormOptimalILC:
        """Re-identify the lifted model from the change between two trials.

        A repeating disturbance that is correlated with the motion (friction reversing with
        the velocity) biases the fit of one trial's ``x_d -> x_meas``; in the change
        between two trials it cancels, and the change of ``x_d`` (the first correction)
        excites exactly the band the learning acts in. The new model replaces the first
        one when it explains the change well (fit above 50 %).
        """
        assert self._refine_model is not None
        u0, y0 = self._refine_model
        du, dy = u - u0, y - y0
        s = self.settings
        if not np.any(du):
            # Nothing changed yet (latency 2): try again on the next update.
            return law
        self._refine_model = None
        try:
            fit = identify_fir(du, dy, self.dt, memory_s=s.fir_memory_s, periodic=s.periodic)
        except ControllerParameterError:
            return law
        if fit.fit_percent < 50.0:
            return law
        self.model = fit.model
        self._events.append(LearningEvent(
            trial, self.axis, "model",
            f"FIR model re-identified from the change of x_d and x_meas between two trials "
            f"(fit {fit.fit_percent:.1f} %, DC gain {fit.model.dc_gain:.3f})",
            self.gain_scale, math.nan))
        return NormOptimalILC(self.model, self.n_samples, s.weights, periodic=s.periodic)

    def update(self, trial: int, x_ref: ArrayLike, x_meas: ArrayLike) -> NDArray[np.float64]:
        """Learn from trial ``trial``; return the flag (4, N) for trial ``trial + latency``.

        Parameters
        ----------
        trial : int
            Index of the trial the data come from; strictly increasing between calls.
        x_ref : array-like, shape (N,), m
            Reference of the trial (without correction).
        x_meas : array-like, shape (N,), m
            Measured position of the trial.
        """
        n = self.n_samples
        x_ref = np.asarray(x_ref, dtype=float)
        x_meas = np.asarray(x_meas, dtype=float)
        if x_ref.shape != (n,) or x_meas.shape != (n,):
            raise ValueError(f"x_ref and x_meas must have shape ({n},), got {x_ref.shape} "
                             f"and {x_meas.shape}")
        if not (np.all(np.isfinite(x_ref)) and np.all(np.isfinite(x_meas))):
            raise ValueError(f"trial {trial}, axis {self.axis}: non-finite reference or "
                             "measurement")
        if self._last_trial is not None and trial <= self._last_trial:
            raise ValueError(f"trial indices must increase: got {trial} after "
                             f"{self._last_trial}")
        s = self.settings
        error = x_ref - x_meas
        rms = float(np.sqrt(np.mean(error**2)))
        self.rms_history.append((trial, rms))
        target = self.target_for_trial(trial)
        decision = self.guard.observe(trial, rms, target)
        if decision.rollback and decision.correction is not None:
            new = decision.correction
            # With latency 2 the next trial already runs a correction from before the
            # rollback; its data must not restart the learning from there.
            self._hold_updates = s.latency - 1
        elif decision.gain_scale == 0.0 or self._hold_updates > 0:
            self._hold_updates = max(0, self._hold_updates - 1)
            new = self.latest_target()
        else:
            applied = self.flag_for_trial(trial)
            law = self._ensure_law(trial, x_ref + applied[0], x_meas)
            delta = applied[0]
            gain = decision.gain_scale * self.schedule_factor
            new = self.shape(delta + law.increment(delta, error, gain))
            if self.updates is not None:
                self.updates += 1
            scale = bound_scale(new, s.guard.max_abs_m, s.guard.max_rate_m_s)
            if scale < 1.0:
                new = new * scale
                self._events.append(LearningEvent(
                    trial, self.axis, "bound",
                    f"correction scaled by {scale:.3g} to respect max |Delta| / max |Delta'|",
                    self.gain_scale, rms))
        self._targets.append((trial + s.latency, new))
        # Only the targets of the last few trials can still be asked for.
        self._targets = self._targets[-(s.latency + 2):]
        self._last_trial = trial
        return self.flag_for_trial(trial + s.latency)


class ILCLearner:
    """Learning of all cylinder axes, one :class:`AxisLearner` each.

    Parameters
    ----------
    n_samples, dt
        As for :class:`AxisLearner`, shared by every axis.
    settings : ILCSettings or sequence of ILCSettings, optional
        One set for all axes or one per axis (default: :class:`ILCSettings()`).
    n_axes : int
        Number of cylinder axes (3 for the rig).
    models : LiftedModel or sequence of (LiftedModel or None), optional
        Lifted models for the norm-optimal law, one for all axes or one per axis.
    """

    def __init__(self, n_samples: int, dt: float,
                 settings: ILCSettings | Sequence[ILCSettings] | None = None, *,
                 n_axes: int = 3,
                 models: LiftedModel | Sequence[LiftedModel | None] | None = None) -> None:
        if settings is None:
            settings = ILCSettings()
        per_axis = [settings] * n_axes if isinstance(settings, ILCSettings) else list(settings)
        if len(per_axis) != n_axes:
            raise ControllerParameterError(f"need {n_axes} ILC settings, got {len(per_axis)}",
                                           source="ilc")
        if {st.periodic for st in per_axis} != {per_axis[0].periodic} or len(
                {st.latency for st in per_axis}) != 1:
            raise ControllerParameterError("all axes must share 'periodic' and 'latency'",
                                           source="ilc")
        if models is None or isinstance(models, LiftedModel):
            model_list: list[LiftedModel | None] = [models] * n_axes
        else:
            model_list = list(models)
        if len(model_list) != n_axes:
            raise ControllerParameterError(f"need {n_axes} lifted models, got {len(model_list)}",
                                           source="ilc.model")
        self.n_samples = int(n_samples)
        self.dt = float(dt)
        self.n_axes = n_axes
        self.axes = [AxisLearner(n_samples, dt, st, axis=i, model=m)
                     for i, (st, m) in enumerate(zip(per_axis, model_list, strict=True))]

    @property
    def settings(self) -> ILCSettings:
        """Settings of axis 0 (all axes share ``periodic`` and ``latency``)."""
        return self.axes[0].settings

    def _columns(self, x: ArrayLike, name: str) -> NDArray[np.float64]:
        x = np.asarray(x, dtype=float)
        if x.ndim == 1 and self.n_axes == 1:
            x = x[:, None]
        if x.shape != (self.n_samples, self.n_axes):
            raise ValueError(f"{name} must have shape ({self.n_samples}, {self.n_axes}), "
                             f"got {x.shape}")
        return x

    def update(self, trial_index: int, x_ref: ArrayLike, x_meas: ArrayLike) -> NDArray[np.float64]:
        """Learn from one trial of every axis.

        Parameters
        ----------
        trial_index : int
            Index of the trial the data belong to (strictly increasing).
        x_ref : array-like, shape (N, n_axes), m
            Cylinder reference of the trial, without the correction.
        x_meas : array-like, shape (N, n_axes), m
            Measured cylinder positions of the trial.

        Returns
        -------
        flag : ndarray, shape (4, N, n_axes)
            Correction flag (m, m/s, m/s^2, m/s^3) for trial ``trial_index + latency``.
        """
        x_ref = self._columns(x_ref, "x_ref")
        x_meas = self._columns(x_meas, "x_meas")
        flags = [ax.update(trial_index, x_ref[:, i], x_meas[:, i])
                 for i, ax in enumerate(self.axes)]
        return np.stack(flags, axis=-1)

    def flag_for_trial(self, trial_index: int) -> NDArray[np.float64]:
        """Correction flag (4, N, n_axes) to apply in ``trial_index``."""
        return np.stack([ax.flag_for_trial(trial_index) for ax in self.axes], axis=-1)

    def best_flag(self) -> NDArray[np.float64]:
        """Per axis the correction flag of its lowest-RMS trial (4, N, n_axes).

        Before any trial, or for an axis without one, the correction in effect.
        """
        out = []
        for ax in self.axes:
            best = ax.guard.best_flag
            out.append(best if best is not None else ax.latest_target())
        return np.stack(out, axis=-1)

    def load_correction(self, correction: ArrayLike, start_trial: int = 0, *,
                        learned_trials: int | None = None) -> None:
        """Start converged: a flag (4, N, n_axes) or a correction (N, n_axes) in m.

        Call before the first update; the correction is in effect from ``start_trial`` on
        (blended in from zero over that period in periodic operation, see
        :meth:`AxisLearner.load`, also for ``learned_trials``).
        """
        c = np.asarray(correction, dtype=float)
        if c.ndim not in (2, 3) or c.shape[-1] != self.n_axes:
            raise ValueError(f"correction must end in an axis dimension of {self.n_axes}, "
                             f"got shape {c.shape}")
        for i, ax in enumerate(self.axes):
            ax.load(c[..., i], start_trial, learned_trials=learned_trials)

    @property
    def kappa(self) -> tuple[int | None, ...]:
        """Phase lead per axis (samples; None until known)."""
        return tuple(ax.kappa for ax in self.axes)

    @property
    def events(self) -> list[LearningEvent]:
        """All events of all axes, in trial order."""
        return sorted((ev for ax in self.axes for ev in ax.events),
                      key=lambda ev: (ev.trial, ev.axis))

    def rms_history(self) -> NDArray[np.float64]:
        """RMS error (m) of every trial learned from, shape (n_trials, n_axes)."""
        return np.array([[r for _, r in ax.rms_history] for ax in self.axes]).T.reshape(
            -1, self.n_axes)

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary: settings, kappa, per-trial RMS per axis (mm), events."""
        st = self.settings
        trials = [t for t, _ in self.axes[0].rms_history]
        rms = self.rms_history()
        return {
            "algorithm": [ax.settings.algorithm for ax in self.axes],
            "periodic": st.periodic,
            "latency": st.latency,
            "q_cutoff_hz": [ax.q_cutoff_hz for ax in self.axes],
            "schedule": st.schedule.kind,
            "learning_gain": [ax.learning_gain for ax in self.axes],
            "kappa_samples": list(self.kappa),
            "gain_scale": [ax.gain_scale for ax in self.axes],
            "trials": [{"trial": int(t), "rms_mm": [1e3 * float(v) for v in rms[k]]}
                       for k, t in enumerate(trials)],
            "events": [ev.as_dict() for ev in self.events],
        }
