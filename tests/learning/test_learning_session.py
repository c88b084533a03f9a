"""The learner objects: continuous periodic operation, latency, three axes, bookkeeping."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from ilc_testkit import Servo, breathing, friction_disturbance, textbook

from tumourmimic.errors import ControllerParameterError
from tumourmimic.learning import AxisLearner, ILCLearner, ILCSettings, heuristic_rate_spectrum

DT = 1e-3
N = 2000


def _continuous(learner: ILCLearner, plants: list[Servo], x_ref: np.ndarray, d: np.ndarray,
                n_trials: int, noise: float = 0.0, seed: int = 0, first_update: int = 0
                ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Run periods back to back (plant state carried over), as the runner will."""
    rng = np.random.default_rng(seed)
    for i, p in enumerate(plants):
        p.reset()
        for _ in range(3):
            p.run(x_ref[:, i])
    errors, flags = [], []
    for j in range(n_trials):
        flag = learner.flag_for_trial(j)
        y = np.column_stack([p.run(x_ref[:, i] + flag[0, :, i]) for i, p in enumerate(plants)])
        y = y + d + noise * rng.standard_normal(y.shape)
        errors.append(x_ref - y)
        flags.append(flag)
        if j >= first_update:
            learner.update(j, x_ref, y)
    return errors, flags


def _three_axes() -> tuple[np.ndarray, np.ndarray]:
    x_ref = np.column_stack([breathing(N, DT, a) for a in (2e-3, 4e-3, 12e-3)])
    d = np.column_stack([friction_disturbance(x_ref[:, i], DT, periodic=True) for i in range(3)])
    return x_ref, d


def test_continuous_operation_joins_periods_without_a_step() -> None:
    x_ref, d = _three_axes()
    learner = ILCLearner(N, DT, textbook(periodic=True, blend_s=0.5))
    plants = [Servo(), Servo(fn_hz=10.0), Servo(fn_hz=6.0, delay=8)]
    _, flags = _continuous(learner, plants, x_ref, d, 6)
    stream = np.concatenate(flags, axis=1)  # (4, 6 N, 3): what the controller sees
    for axis in range(3):
        for m in range(4):
            jumps = np.abs(np.diff(stream[m, :, axis]))
            inside = np.max(np.delete(jumps, np.arange(N - 1, stream.shape[1] - 1, N)))
            at_boundaries = jumps[N - 1::N]
            assert np.all(at_boundaries <= 1.05 * inside + 1e-15), (axis, m)
    # the same learning without the blend steps at the boundaries
    hard = ILCLearner(N, DT, textbook(periodic=True, blend_s=0.0))
    _, hard_flags = _continuous(hard, [Servo(), Servo(fn_hz=10.0), Servo(fn_hz=6.0, delay=8)],
                                x_ref, d, 3)
    step = np.abs(hard_flags[1][0, 0] - hard_flags[0][0, -1])
    assert np.all(step > 10 * np.max(np.abs(np.diff(stream[0], axis=0)), axis=0))


@pytest.mark.parametrize("latency", [1, 2])
def test_continuous_operation_converges_to_the_predicted_limit(latency: int) -> None:
    plant = Servo()
    x_ref = breathing(N, DT)[:, None]
    d = friction_disturbance(x_ref[:, 0], DT, periodic=True)[:, None]
    st = textbook(periodic=True, latency=latency)
    learner = ILCLearner(N, DT, st, n_axes=1)
    errors, _ = _continuous(learner, [plant], x_ref, d, 25 if latency == 1 else 40)
    kappa = learner.kappa[0]
    assert kappa is not None
    q = AxisLearner(N, DT, st).q
    assert heuristic_rate_spectrum(plant.model, N, q, st.gamma, kappa).max() < 0.55
    freqs = np.fft.rfftfreq(N, DT)
    qk = q.gain(freqs)
    lk = np.exp(2j * np.pi * freqs * kappa * DT)
    gk = plant.model.circulant_spectrum(N)
    e0 = np.fft.rfft(errors[0][:, 0])
    e_inf = np.fft.irfft((1 - qk) * e0 / (1 - qk + st.gamma * qk * lk * gk), n=N)
    rms = [float(np.sqrt(np.mean(e**2))) for e in errors]
    assert rms[-1] == pytest.approx(float(np.sqrt(np.mean(e_inf**2))), rel=0.01)
    # the error falls every trial (latency 2: every other trial) until close to the limit
    step = latency
    for a, b in zip(rms[: 8 * step], rms[step: 9 * step], strict=True):
        if a > 2 * rms[-1]:
            assert b < a


def test_latency_two_returns_the_flag_two_trials_ahead() -> None:
    x_ref, _ = _three_axes()
    learner = ILCLearner(N, DT, textbook(periodic=True, latency=2, kappa=30))
    y = x_ref - 1e-4
    out = learner.update(0, x_ref, y)
    assert np.array_equal(out, learner.flag_for_trial(2))
    assert np.all(learner.flag_for_trial(1) == 0.0)  # trial 1 was already running
    assert np.any(out != 0.0)


def test_three_axes_learn_independently() -> None:
    x_ref, d = _three_axes()
    d[:, 0] = 0.0
    plants = [Servo(), Servo(), Servo()]
    st = textbook(periodic=True, kappa=34, blend_s=0.0)
    learner = ILCLearner(N, DT, st)
    errors, _ = _continuous(learner, plants, x_ref, d, 12)
    rms = learner.rms_history()
    assert rms.shape == (12, 3)
    assert np.all(rms[-1] < 0.05 * rms[0])
    summary = learner.summary()
    json.dumps(summary)
    assert len(summary["trials"]) == 12
    assert summary["kappa_samples"] == [34, 34, 34]
    # the same data on a single-axis learner gives the same correction
    single = ILCLearner(N, DT, st, n_axes=1)
    for j, e in enumerate(errors):
        single.update(j, x_ref[:, 2], x_ref[:, 2] - e[:, 2])
    assert np.allclose(single.flag_for_trial(12)[..., 0], learner.flag_for_trial(12)[..., 2])


def test_loaded_correction_starts_converged() -> None:
    x_ref, d = _three_axes()
    plants = [Servo(), Servo(), Servo()]
    st = textbook(periodic=True)
    learner = ILCLearner(N, DT, st)
    errors, _ = _continuous(learner, plants, x_ref, d, 20)
    best = learner.best_flag()
    fresh = ILCLearner(N, DT, st)
    fresh.load_correction(best)
    # Period 0 blends the stored correction in from zero (no step when the rig already
    # runs); the runner does not learn from that period, as the documentation says.
    errors2, flags2 = _continuous(fresh, [Servo(), Servo(), Servo()], x_ref, d, 4,
                                  first_update=1)
    assert np.all(flags2[0][:, 0] == 0.0)
    assert np.allclose(flags2[0][:, -1], best[:, -1])
    assert np.allclose(flags2[1], best)

    def rms(e: np.ndarray) -> np.ndarray:
        return np.sqrt(np.mean(e**2, axis=0))

    converged = rms(errors[-1])
    assert np.all(rms(errors2[1]) < 1.2 * converged)
    assert np.all(rms(errors2[3]) < 1.2 * converged)
    assert fresh.events[0].action == "loaded"


def test_bad_input_is_refused() -> None:
    learner = ILCLearner(N, DT)
    x = np.zeros((N, 3))
    with pytest.raises(ValueError, match="shape"):
        learner.update(0, x[:, :2], x[:, :2])
    learner.update(0, x, x + 1e-5)
    with pytest.raises(ValueError, match="increase"):
        learner.update(0, x, x)
    bad = x.copy()
    bad[5, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        learner.update(1, x, bad)
    with pytest.raises(ControllerParameterError, match="algorithm"):
        ILCSettings(algorithm="pid")
    with pytest.raises(ControllerParameterError, match="latency"):
        ILCSettings(latency=3)


def test_learning_never_imports_the_twin_or_the_controller() -> None:
    code = ("import sys, tumourmimic.learning; "
            "bad = [m for m in sys.modules if m.startswith(('tumourmimic.twin', "
            "'tumourmimic.control', 'tumourmimic.experiment'))]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


def test_norm_optimal_copes_with_an_axis_that_does_not_move() -> None:
    x_ref, d = _three_axes()
    x_ref[:, 0] = 1e-3  # this axis holds still; only its disturbance is there
    learner = ILCLearner(N, DT, textbook(algorithm="norm-optimal", periodic=True))
    errors, _ = _continuous(learner, [Servo(), Servo(), Servo()], x_ref, d, 8)
    models = [ev for ev in learner.events if ev.action == "model"]
    assert any(ev.axis == 0 and "did not move" in ev.detail for ev in models)
    assert any(ev.axis == 0 and "re-identified" in ev.detail for ev in models)
    rms = np.sqrt(np.mean(np.array(errors) ** 2, axis=1))
    assert np.all(rms[-1] < 0.1 * rms[0])
