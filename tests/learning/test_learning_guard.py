"""The guard: rollback and gain reduction on growing error, bounds on the correction."""

from __future__ import annotations

import numpy as np
import pytest
from ilc_testkit import (
    Servo,
    breathing,
    continuous,
    friction_disturbance,
    learning_trials,
    textbook,
)

from tumourmimic.errors import ControllerParameterError
from tumourmimic.learning import (
    AxisLearner,
    Guard,
    GuardSettings,
    ILCLearner,
    bound_scale,
    heuristic_rate_spectrum,
)
from tumourmimic.learning.guard import scatter_estimate, trend_test


def _flag(value: float, n: int = 4) -> np.ndarray:
    return np.full((4, n), value)


def test_guard_rolls_back_on_a_geometric_growth_and_halves_the_gain() -> None:
    guard = Guard(GuardSettings(), axis=1)
    # converges to 0.3, then grows by 50 % per trial
    rms = [1.0, 0.5, 0.3, 0.31, 0.45, 0.68, 1.0]
    decisions = [guard.observe(j, r, _flag(j)) for j, r in enumerate(rms)]
    assert not any(d.rollback for d in decisions[:-1])
    last = decisions[-1]
    assert last.rollback
    assert last.gain_scale == 0.5
    assert last.correction is not None and np.all(last.correction == 2.0)  # trial 2 was best
    (event,) = guard.events
    assert (event.trial, event.axis, event.action) == (6, 1, "rollback")
    assert "trial 2" in event.detail and "0.5" in event.detail


def test_guard_needs_consecutive_growth_not_one_outlier() -> None:
    guard = Guard(GuardSettings())
    # one bad trial, four times the level, then back: no trend, no rollback
    for j, r in enumerate([1.0, 0.5, 0.3, 0.3, 0.3, 1.2, 0.3, 0.3]):
        assert not guard.observe(j, r, _flag(j)).rollback


def _runs_with_action(sigma: float, n_runs: int, n_trials: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    acted = 0
    for _ in range(n_runs):
        guard = Guard(GuardSettings())
        # a learning that converges within a few trials, then a flat level with scatter
        level = 20e-6 * (1.0 + 0.8 * np.exp(-np.arange(n_trials) / 1.5))
        rms = level * np.exp(sigma * rng.standard_normal(n_trials))
        acted += any(guard.observe(j, r, _flag(0.0)).rollback for j, r in enumerate(rms))
    return acted / n_runs


@pytest.mark.parametrize(("sigma", "bound"), [(0.05, 0.005), (0.10, 0.03), (0.15, 0.10)])
def test_guard_false_alarm_rate_on_stationary_scatter(sigma: float, bound: float) -> None:
    # the measured trial-to-trial scatter of ln(rms) per axis is 0.03-0.13 (ILC off);
    # a rule on single values, "two rises by 2 % and 1.5 x the best trial", acts in 15 % of
    # such runs at 0.10 and 71 % at 0.15
    assert _runs_with_action(sigma, 600, 30, seed=7) <= bound


def test_guard_still_catches_a_slow_divergence_in_the_scatter() -> None:
    rng = np.random.default_rng(3)
    delays = []
    for _ in range(200):
        x = 0.05 * rng.standard_normal(40)
        x[10:] += np.log(1.1) * np.arange(30)      # +10 % per trial from trial 10
        guard = Guard(GuardSettings())
        hit = [j for j, v in enumerate(20e-6 * np.exp(x))
               if guard.observe(j, v, _flag(0.0)).rollback]
        delays.append(hit[0] - 10 if hit else 99)
    delays_a = np.array(delays)
    assert np.all(delays_a >= 0)                   # never before the growth started
    assert np.percentile(delays_a, 90) <= 8


def test_scatter_estimate_ignores_a_linear_trend() -> None:
    rng = np.random.default_rng(5)
    x = 0.08 * rng.standard_normal(200)
    trend = x + 0.3 * np.arange(200)              # +35 % per trial
    a = scatter_estimate(x, 0.05, 2.0, 0.01)
    b = scatter_estimate(trend, 0.05, 2.0, 0.01)
    assert a == pytest.approx(0.08, rel=0.15)
    assert b == pytest.approx(a, rel=1e-9)
    # before any second difference: the prior
    assert scatter_estimate([0.0, 1.0], 0.05, 2.0, 0.01) == pytest.approx(0.05)


def test_trend_test_of_a_straight_line() -> None:
    t = trend_test(np.log(1.2) * np.arange(4) + 1.0, 0.1)
    assert t.slope == pytest.approx(np.log(1.2))
    assert t.level == pytest.approx(1.0 + 3 * np.log(1.2))
    assert t.t == pytest.approx(np.log(1.2) * np.sqrt(5.0) / 0.1)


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
    with pytest.raises(ControllerParameterError, match="window_trials"):
        GuardSettings(window_trials=2)
    with pytest.raises(ControllerParameterError, match="alarm_z"):
        GuardSettings(alarm_z=0.0)
    # counts of trials are whole numbers, and a bool is not one
    for bad in ({"growth_trials": 2.5}, {"growth_trials": True}, {"window_trials": 6.0},
                {"alarm_z": True}):
        with pytest.raises(ControllerParameterError, match=next(iter(bad))):
            GuardSettings(**bad)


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
    errors, _ = learning_trials(learner, x_ref, 20, continuous(plant, x_ref, d, 2e-6, rng))
    rms = [np.sqrt(np.mean(e ** 2)) for e in errors]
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
    errors, _ = learning_trials(learner, x_ref, 40, continuous(plant, x_ref, d))
    rms = [np.sqrt(np.mean(e ** 2)) for e in errors]
    rollbacks = [ev for ev in learner.events if ev.action == "rollback"]
    assert rollbacks
    assert learner.axes[0].gain_scale == 0.5
    assert max(rms[-4:]) < 0.05 * rms[0]
