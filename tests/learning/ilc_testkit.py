"""A linear stand-in for one closed-loop axis, for the learning tests (imported by them).

Second-order position servo (natural frequency 8 Hz, damping 0.7, ZOH at the sample time)
with a pure dead time, plus a known repeating output disturbance that looks like the
friction lag at motion reversals and a small harmonic. Nothing here knows the learning
code: it is the "plant" the learner is run against.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from tumourmimic.learning import GainSchedule, ILCSettings, LiftedModel, NormOptimalWeights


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
