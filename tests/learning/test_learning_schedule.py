"""The gain schedule: Kalman gains of an averaging estimate, and what they do to the noise."""

from __future__ import annotations

import numpy as np
import pytest
from ilc_testkit import Servo, breathing, friction_disturbance, textbook

from tumourmimic.errors import ControllerParameterError
from tumourmimic.learning import (
    RIG_Q_CUTOFFS_HZ,
    GainSchedule,
    GuardSettings,
    ILCLearner,
    ILCSettings,
    NormOptimalWeights,
    kalman_gains,
)
from tumourmimic.learning.schedule import drift_ratio

DT = 1e-3
N = 2000
# the guard would roll back on the noise now and then: off for the statistics
NO_GUARD = GuardSettings(best_margin=1e9, max_abs_m=None, max_rate_m_s=None)


def test_without_drift_the_gains_are_a_running_mean() -> None:
    # g_j = 1 / (j + 1/g_0): the mean of the trials with 1/g_0 - 1 virtual zero trials
    g = kalman_gains(0.5, 0.0, 12)
    assert np.allclose(g, [1.0 / (j + 2.0) for j in range(12)], rtol=1e-12)
    g = kalman_gains(0.25, 0.0, 5)
    assert np.allclose(g, [1.0 / (j + 4.0) for j in range(5)], rtol=1e-12)


def test_with_drift_the_gains_fall_to_the_steady_gain() -> None:
    g = np.array(kalman_gains(0.5, 0.05, 300))
    assert np.all(np.diff(g) < 0.0)
    assert g[-1] == pytest.approx(0.05, rel=1e-6)
    # the steady gain is the fixed point of the Riccati recursion with lambda = g^2/(1-g)
    lam = drift_ratio(0.05)
    assert (0.05 + lam) / (1.0 + 0.05 + lam) == pytest.approx(0.05, rel=1e-12)
    # a gain that starts below the steady one rises to it
    g = np.array(kalman_gains(0.01, 0.05, 300))
    assert np.all(np.diff(g) > 0.0) and g[-1] == pytest.approx(0.05, rel=1e-6)


def test_schedule_factor() -> None:
    kal = GainSchedule("kalman", steady_gain=0.05)
    assert kal.factor(0.5, 0) == 1.0
    assert kal.factor(0.5, 3) == pytest.approx((1.0 / 5.0 + 0.0) / 0.5, rel=0.05)
    assert kal.factor(0.5, None) == pytest.approx(0.1)
    assert GainSchedule("constant").factor(0.5, 7) == 1.0
    assert GainSchedule("kalman", steady_gain=0.6).factor(0.5, 7) == 1.0
    with pytest.raises(ControllerParameterError):
        GainSchedule("kalman", steady_gain=1.0)
    with pytest.raises(ControllerParameterError):
        GainSchedule("average")  # type: ignore[arg-type]


def test_first_gain_of_both_laws() -> None:
    assert ILCSettings(gamma=0.3).first_gain == 0.3
    st = ILCSettings(algorithm="norm-optimal", weights=NormOptimalWeights(1.0, 1.0, 0.0))
    assert st.first_gain == 0.5


def test_per_axis_cutoffs() -> None:
    learner = ILCLearner(N, DT, ILCSettings(periodic=True))
    assert [ax.q_cutoff_hz for ax in learner.axes] == list(RIG_Q_CUTOFFS_HZ)
    assert learner.summary()["q_cutoff_hz"] == list(RIG_Q_CUTOFFS_HZ)
    one = ILCLearner(N, DT, ILCSettings(q_cutoff_hz=4.0))
    assert [ax.q_cutoff_hz for ax in one.axes] == [4.0, 4.0, 4.0]
    with pytest.raises(ControllerParameterError):
        ILCSettings(q_cutoff_hz=(2.0, -1.0, 3.0))
    with pytest.raises(ControllerParameterError):
        ILCLearner(N, DT, ILCSettings(q_cutoff_hz=(2.0, 3.0)))


def _band_noise(rng: np.random.Generator, n: int, f_max_hz: float, rms: float) -> np.ndarray:
    """Periodic white noise inside 0 < f <= f_max_hz (where Q = 1 and the loop follows)."""
    spec = np.zeros(n // 2 + 1, dtype=complex)
    k = np.arange(1, int(f_max_hz * n * DT) + 1)
    spec[k] = rng.standard_normal(k.size) + 1j * rng.standard_normal(k.size)
    x = np.fft.irfft(spec, n=n)
    return x * rms / np.sqrt(np.mean(x**2))


def _correction_noise(settings: ILCSettings, n_trials: int, n_runs: int) -> np.ndarray:
    """Mean square (over runs) of the part of the correction that comes from the noise.

    The learner and the plant are linear, so the correction of a noisy run minus that of
    the noise-free run is exactly the learner's response to the non-repeating error.
    """
    x_ref = breathing(N, DT)[:, None]
    d = friction_disturbance(x_ref[:, 0], DT, periodic=True)[:, None]
    out = np.zeros(n_trials)
    for run in range(n_runs):
        rng = np.random.default_rng(run)
        noise = [_band_noise(rng, N, 1.0, 4e-5)[:, None] for _ in range(n_trials)]
        flags = []
        for with_noise in (True, False):
            learner = ILCLearner(N, DT, settings, n_axes=1)
            plant = Servo()
            for _ in range(3):
                plant.run(x_ref[:, 0])
            run_flags = []
            for j in range(n_trials):
                flag = learner.flag_for_trial(j)
                y = plant.run(x_ref[:, 0] + flag[0, :, 0])[:, None] + d
                if with_noise:
                    y = y + noise[j]
                run_flags.append(flag[0, :, 0])
                learner.update(j, x_ref, y)
            flags.append(np.array(run_flags))
        out += np.mean((flags[0] - flags[1]) ** 2, axis=1)
    return out / n_runs


def test_the_kalman_gain_averages_the_non_repeating_error_away() -> None:
    sigma2 = 4e-5**2
    trials = np.arange(16)
    kalman = _correction_noise(textbook(periodic=True, kappa=30, blend_s=0.0, guard=NO_GUARD,
                                        schedule=GainSchedule("kalman", 0.0)), 16, 6)
    constant = _correction_noise(textbook(periodic=True, kappa=30, blend_s=0.0,
                                          guard=NO_GUARD), 16, 6)
    # Trial j runs the correction of j updates. Kalman (g_0 = 1/2, no drift): the mean of
    # j trials' noise shrunk by j/(j+1): variance j sigma^2 / (j + 1)^2, falling as 1/j.
    predicted_kalman = trials * sigma2 / (trials + 1.0) ** 2
    # constant gain 1/2: exponential average, variance -> gamma / (2 - gamma) sigma^2
    g = 0.5
    predicted_constant = g / (2 - g) * sigma2 * (1 - (1 - g) ** (2 * trials))
    # few noise bins per trial: compare the trials 6-15 together, each within a factor
    late = slice(6, 16)
    assert np.sum(kalman[late]) == pytest.approx(np.sum(predicted_kalman[late]), rel=0.2)
    assert np.sum(constant[late]) == pytest.approx(np.sum(predicted_constant[late]), rel=0.2)
    assert np.allclose(kalman[late], predicted_kalman[late], rtol=0.5, atol=0.0)
    assert np.sum(kalman[10:]) < 0.4 * np.sum(constant[10:])
    assert np.mean(kalman[13:]) < 0.7 * np.mean(kalman[5:8])


def test_the_kalman_schedule_still_learns_the_repeating_error() -> None:
    x_ref = breathing(N, DT)[:, None]
    d = friction_disturbance(x_ref[:, 0], DT, periodic=True)[:, None]
    rms = {}
    for name, schedule in (("kalman", GainSchedule("kalman", 0.05)),
                           ("constant", GainSchedule("constant"))):
        learner = ILCLearner(N, DT, textbook(periodic=True, blend_s=0.0, schedule=schedule),
                             n_axes=1)
        plant = Servo()
        for _ in range(3):
            plant.run(x_ref[:, 0])
        out = []
        for j in range(25):
            flag = learner.flag_for_trial(j)
            y = plant.run(x_ref[:, 0] + flag[0, :, 0])[:, None] + d
            out.append(float(np.sqrt(np.mean((x_ref - y) ** 2))))
            learner.update(j, x_ref, y)
        rms[name] = np.array(out)
    # slower than the constant gain, but the repeating error is largely gone
    assert rms["kalman"][-1] < 0.2 * rms["kalman"][0]
    assert np.all(np.diff(rms["kalman"][2:]) < 1e-3 * rms["kalman"][0])
    assert rms["constant"][-1] <= rms["kalman"][-1]


def test_a_loaded_correction_goes_on_at_the_steady_gain() -> None:
    st = ILCSettings(periodic=True)
    learner = ILCLearner(N, DT, st)
    assert learner.axes[0].schedule_factor == 1.0
    learner.load_correction(np.zeros((N, 3)))
    ax = learner.axes[0]
    assert ax.schedule_factor == pytest.approx(st.schedule.steady_gain / st.first_gain)
    assert ax.learning_gain == pytest.approx(st.schedule.steady_gain)
    resumed = ILCLearner(N, DT, st)
    resumed.load_correction(np.zeros((N, 3)), learned_trials=4)
    assert resumed.axes[0].schedule_factor == pytest.approx(
        st.schedule.factor(st.first_gain, 4))
