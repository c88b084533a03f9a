"""The guard: rollback and gain reduction on growing error, bounds on the correction."""

from __future__ import annotations

import numpy as np
import pytest
from ilc_testkit import Servo, breathing, friction_disturbance, textbook

from tumourmimic.errors import ControllerParameterError
from tumourmimic.learning import (
    AxisLearner,
    Guard,
    GuardSettings,
    ILCLearner,
    bound_scale,
    heuristic_rate_spectrum,
)


def _flag(value: float, n: int = 4) -> np.ndarray:
    return np.full((4, n), value)


def test_guard_rolls_back_after_two_growing_trials_and_halves_the_gain() -> None:
    guard = Guard(GuardSettings(), axis=1)
    rms = [1.0, 0.5, 0.3, 0.6, 0.9]
    decisions = [guard.observe(j, r, _flag(j)) for j, r in enumerate(rms)]
    assert not any(d.rollback for d in decisions[:4])
    last = decisions[-1]
    assert last.rollback
    assert last.gain_scale == 0.5
    assert last.correction is not None and np.all(last.correction == 2.0)  # trial 2 was best
    (event,) = guard.events
    assert (event.trial, event.axis, event.action) == (4, 1, "rollback")
    assert "trial 2" in event.detail and "0.5" in event.detail


def test_guard_ignores_jitter_near_the_limit() -> None:
    guard = Guard(GuardSettings())
    # growth twice, but within 1.5 x the best: a learning settling onto its limit
    for j, r in enumerate([1.0, 0.20, 0.21, 0.25, 0.28, 0.22, 0.24, 0.27]):
        assert not guard.observe(j, r, _flag(j)).rollback


def test_guard_freezes_below_the_minimum_gain() -> None:
    guard = Guard(GuardSettings(min_gain_scale=0.3, best_margin=1.0))
    rms = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    out = [guard.observe(j, r, _flag(j)) for j, r in enumerate(rms)]
    assert out[2].rollback and out[2].gain_scale == 0.5
    assert out[5].rollback and out[5].gain_scale == 0.0
    assert [ev.action for ev in guard.events] == ["rollback", "frozen"]


def test_bound_scale() -> None:
    flag = np.zeros((4, 10))
    flag[0, 3] = 4e-3
    flag[1, 5] = -0.2
    assert bound_scale(flag, 2e-3, None) == pytest.approx(0.5)
    assert bound_scale(flag, 2e-3, 0.05) == pytest.approx(0.25)
    assert bound_scale(flag, None, None) == 1.0


def test_guard_settings_are_validated() -> None:
    with pytest.raises(ControllerParameterError, match="gain_factor"):
        GuardSettings(gain_factor=1.5)
    with pytest.raises(ControllerParameterError, match="max_abs_m"):
        GuardSettings(max_abs_m=-1.0)


def test_guard_catches_a_too_high_gain_in_continuous_operation() -> None:
    plant = Servo()
    dt, n = plant.dt, 2000
    x_ref = breathing(n, dt)
    d = friction_disturbance(x_ref, dt, periodic=True)
    gamma, kappa = 2.5, 36
    st = textbook(gamma=gamma, kappa=kappa, periodic=True)
    q = AxisLearner(n, dt, st).q
    # the lifted model says: diverges at this gain, converges at half of it
    assert heuristic_rate_spectrum(plant.model, n, q, gamma, kappa).max() > 1.4
    assert heuristic_rate_spectrum(plant.model, n, q, gamma / 2, kappa).max() < 0.3
    learner = ILCLearner(n, dt, st, n_axes=1)
    rng = np.random.default_rng(11)
    plant.reset()
    for _ in range(3):
        plant.run(x_ref)
    rms = []
    for j in range(20):
        flag = learner.flag_for_trial(j)
        y = plant.run(x_ref + flag[0, :, 0]) + d + 2e-6 * rng.standard_normal(n)
        rms.append(np.sqrt(np.mean((x_ref - y) ** 2)))
        learner.update(j, x_ref, y)
    rollbacks = [ev for ev in learner.events if ev.action == "rollback"]
    assert rollbacks, "the guard did not act"
    first = rollbacks[0]
    assert first.trial == 2 and first.gain_scale == 0.5
    assert rms[1] > rms[0] and rms[2] > rms[1]
    # the trial after the rollback runs the best correction again (trial 0: none at all)
    assert rms[3] == pytest.approx(rms[0], rel=0.05)
    assert learner.axes[0].gain_scale == 0.5
    assert max(rms[-5:]) < 0.05 * rms[0]
    summary = learner.summary()
    assert summary["events"][0]["action"] in ("kappa", "rollback")
    assert any(ev["action"] == "rollback" and ev["trial"] == 2 for ev in summary["events"])


def test_guard_with_latency_two_restarts_both_interleaved_sequences() -> None:
    plant = Servo()
    dt, n = plant.dt, 2000
    x_ref = breathing(n, dt)
    d = friction_disturbance(x_ref, dt, periodic=True)
    st = textbook(gamma=2.5, kappa=36, periodic=True, latency=2)
    learner = ILCLearner(n, dt, st, n_axes=1)
    plant.reset()
    for _ in range(3):
        plant.run(x_ref)
    rms = []
    for j in range(40):
        flag = learner.flag_for_trial(j)
        y = plant.run(x_ref + flag[0, :, 0]) + d
        rms.append(np.sqrt(np.mean((x_ref - y) ** 2)))
        learner.update(j, x_ref, y)
    rollbacks = [ev for ev in learner.events if ev.action == "rollback"]
    assert rollbacks
    assert learner.axes[0].gain_scale == 0.5
    assert max(rms[-4:]) < 0.05 * rms[0]
