"""A linear stand-in for one closed-loop axis, for the learning tests (imported by them).

Second-order position servo (natural frequency 8 Hz, damping 0.7, ZOH at the sample time)
with a pure dead time, plus a known repeating output disturbance that looks like the
friction lag at motion reversals and a small harmonic. Nothing here knows the learning
code: it is the "plant" the learner is run against.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from tumourmimic.learning import (
    GainSchedule,
    GuardSettings,
    ILCLearner,
    ILCSettings,
    LiftedModel,
    NormOptimalWeights,
)

#: A guard without correction bounds (the convergence limits are those of the bare law).
NO_BOUNDS = GuardSettings(max_abs_m=None, max_rate_m_s=None)


@dataclass
class Servo:
    """``x_meas = G x_d + d`` with ``G(s) = wn^2 / (s^2 + 2 zeta wn s + wn^2) e^(-s T_d)``."""

    dt: float = 1e-3
    fn_hz: float = 8.0
    zeta: float = 0.7
    delay: int = 5
    b: NDArray[np.float64] = field(init=False)
    a: NDArray[np.float64] = field(init=False)
    zi: NDArray[np.float64] = field(init=False)

    def __post_init__(self) -> None:
        wn = 2.0 * np.pi * self.fn_hz
        bd, ad, _ = signal.cont2discrete(([wn**2], [1.0, 2.0 * self.zeta * wn, wn**2]),
                                         self.dt, method="zoh")
        self.b = np.concatenate([np.zeros(self.delay), np.ravel(bd)]) / ad[0]
        self.a = np.asarray(ad, dtype=float) / ad[0]
        self.reset()

    @property
    def order(self) -> int:
        return max(self.a.size, self.b.size) - 1

    def reset(self) -> None:
        """At rest at zero."""
        self.zi = np.zeros(self.order)

    def run(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """Continue the simulation over the input samples ``u``."""
        y, self.zi = signal.lfilter(self.b, self.a, u, zi=self.zi)
        return y

    def impulse_response(self, n: int = 3000) -> NDArray[np.float64]:
        imp = np.zeros(n)
        imp[0] = 1.0
        return signal.lfilter(self.b, self.a, imp)

    @property
    def model(self) -> LiftedModel:
        return LiftedModel.from_impulse_response(self.impulse_response(), self.dt)

    @property
    def group_delay_s(self) -> float:
        """Low-frequency group delay: dead time plus ``2 zeta / wn``."""
        return self.delay * self.dt + 2.0 * self.zeta / (2.0 * np.pi * self.fn_hz)

    def state_space(self) -> tuple[NDArray[np.float64], ...]:
        return signal.tf2ss(np.pad(self.b, (0, max(0, self.a.size - self.b.size))),
                            np.pad(self.a, (0, max(0, self.b.size - self.a.size))))

    def periodic_response(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """Periodic steady-state response to one period ``u`` (the circulant lifted model)."""
        self.reset()
        for _ in range(3):
            self.run(u)
        return self.run(u)


def breathing(n: int, dt: float, amplitude: float = 6e-3) -> NDArray[np.float64]:
    """One period of a cos^4 breathing curve (m), period ``n dt``."""
    t = np.arange(n) * dt
    return amplitude * (1.0 - np.cos(np.pi * t / (n * dt)) ** 4)


def velocity(x: NDArray[np.float64], dt: float, periodic: bool) -> NDArray[np.float64]:
    if periodic:
        jw = 2j * np.pi * np.fft.rfftfreq(x.size, dt)
        return np.fft.irfft(np.fft.rfft(x) * jw, n=x.size)
    return np.gradient(x, dt)


def friction_disturbance(x_ref: NDArray[np.float64], dt: float,
                         periodic: bool) -> NDArray[np.float64]:
    """Repeating output disturbance (m): lag at reversals plus a harmonic."""
    t = np.arange(x_ref.size) * dt
    v = velocity(x_ref, dt, periodic)
    return -1.5e-4 * np.tanh(v / 2e-3) + 5e-5 * np.sin(2.0 * np.pi * 1.5 * t + 0.4)


def trace(n: int, dt: float, lead_in_s: float = 0.3) -> NDArray[np.float64]:
    """A non-periodic, breathing-like trace (m) that starts at rest after a lead-in."""
    t = np.arange(n) * dt
    s = np.clip(t - lead_in_s, 0.0, None)
    return 5e-3 * (1.0 - np.cos(np.pi * s / 1.2) ** 4) * (1.0 + 0.2 * np.sin(2 * np.pi * 0.3 * s))



def learning_trials(learner: ILCLearner, x_ref: NDArray[np.float64], n_trials: int,
                    respond: Callable[[NDArray[np.float64]], NDArray[np.float64]]
                    ) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
    """Trials ``0 .. n_trials - 1`` of one axis: the errors and the corrections applied.

    Trial ``j`` commands ``x_ref`` plus the learner's correction, ``respond(command)`` is
    what the axis measures (the plant, its disturbance, any noise), and the learner
    updates on it.
    """
    errors, corrections = [], []
    for j in range(n_trials):
        delta = learner.flag_for_trial(j)[0, :, 0]
        y = respond(x_ref + delta)
        errors.append(x_ref - y)
        corrections.append(delta)
        learner.update(j, x_ref, y)
    return errors, corrections


def from_rest(plant: Servo) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """The response of a replay that starts from rest (the plant reset before each)."""
    def respond(u: NDArray[np.float64]) -> NDArray[np.float64]:
        plant.reset()
        return plant.run(u)
    return respond


def continuous(plant: Servo, x_ref: NDArray[np.float64], d: NDArray[np.float64],
               noise: float = 0.0, rng: np.random.Generator | None = None
               ) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """The response of periods run back to back, as the runner runs them.

    The plant is first settled on ``x_ref`` over three periods; each trial then goes on
    from the state the last one left. The response is the plant's output plus ``d`` and,
    with ``noise`` > 0, white noise of that standard deviation drawn from ``rng``.
    """
    plant.reset()
    for _ in range(3):
        plant.run(x_ref)

    def respond(u: NDArray[np.float64]) -> NDArray[np.float64]:
        y = plant.run(u) + d
        if noise:
            assert rng is not None
            y = y + noise * rng.standard_normal(u.size)
        return y
    return respond


def textbook(**kwargs: Any) -> ILCSettings:
    """Settings of the textbook law the convergence theory is about: constant gain.

    The shipped defaults learn with a falling (Kalman) gain and per-axis Q cutoffs measured
    on the twin; the tests of the convergence conditions and limits of
    ``Delta+ = Q(Delta + gamma q^kappa e)`` and of the norm-optimal update fix the gain
    (``GainSchedule("constant")``), one 5 Hz cutoff and ``w_d = 0.1`` unless given.
    """
    kwargs.setdefault("q_cutoff_hz", 5.0)
    kwargs.setdefault("schedule", GainSchedule("constant"))
    kwargs.setdefault("weights", NormOptimalWeights(change=0.1))
    return ILCSettings(**kwargs)
