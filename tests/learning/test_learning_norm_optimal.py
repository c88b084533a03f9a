"""Norm-optimal ILC: the solvers, the lifted model, identification, convergence."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from ilc_testkit import (
    NO_BOUNDS,
    Servo,
    breathing,
    continuous,
    friction_disturbance,
    from_rest,
    learning_trials,
    textbook,
    trace,
)

from tumourmimic.learning import (
    AxisLearner,
    ILCLearner,
    LiftedModel,
    NormOptimalILC,
    NormOptimalWeights,
    identify_fir,
    norm_optimal_rate_spectrum,
)


def test_lifted_model_from_state_space_step_and_impulse_agree() -> None:
    plant = Servo()
    a, b, c, d = plant.state_space()
    from_ss = LiftedModel.from_state_space(a, b, c, d, plant.dt)
    h = plant.impulse_response(from_ss.n_taps)
    assert np.max(np.abs(from_ss.impulse_response - h)) < 1e-10
    # a long dead time (much longer than the state dimension) is not taken for the tail
    slow = Servo(delay=40)
    a2, b2, c2, d2 = slow.state_space()
    long_dead = LiftedModel.from_state_space(a2, b2, c2, d2, slow.dt)
    assert long_dead.dc_gain == pytest.approx(1.0, abs=1e-6)
    from_step = LiftedModel.from_step_response(np.cumsum(h), plant.dt)
    assert np.allclose(from_step.impulse_response, h, atol=1e-14)
    assert from_ss.dc_gain == pytest.approx(1.0, abs=1e-6)
    # products by FFT equal the dense lifted matrices
    rng = np.random.default_rng(0)
    u = rng.standard_normal(500)
    for periodic in (False, True):
        g = from_ss.matrix(500, periodic=periodic)
        assert np.allclose(from_ss.apply(u, periodic=periodic), g @ u, atol=1e-12)
        assert np.allclose(from_ss.apply_transpose(u, periodic=periodic), g.T @ u, atol=1e-12)


@pytest.mark.parametrize("n, periodic", [(600, True), (600, False), (2500, False)])
def test_increment_solves_the_normal_equations(n: int, periodic: bool) -> None:
    """DFT (periodic), Cholesky (short) and preconditioned CG (long) give the same answer."""
    model = Servo().model
    w = NormOptimalWeights(error=1.0, change=0.05, correction=1e-3)
    rng = np.random.default_rng(1)
    e, delta = rng.standard_normal(n), rng.standard_normal(n)
    law = NormOptimalILC(model, n, w, periodic=periodic, dense_max=1000)
    step = law.increment(delta, e)
    g = model.matrix(n, periodic=periodic)
    a = w.error * g.T @ g + (w.change + w.correction) * np.eye(n)
    expected = np.linalg.solve(a, w.error * g.T @ e - w.correction * delta)
    assert np.max(np.abs(step - expected)) < 1e-5 * np.max(np.abs(expected))


def test_norm_optimal_is_tractable_for_a_60_s_trace_at_1_khz() -> None:
    plant = Servo()
    n = 60_000
    x_ref = trace(n, plant.dt)
    y = plant.run(x_ref) + friction_disturbance(x_ref, plant.dt, periodic=False)
    st = textbook(algorithm="norm-optimal", periodic=False)
    learner = ILCLearner(n, plant.dt, st, n_axes=1, models=plant.model)
    flag = learner.update(0, x_ref, y)
    assert flag.shape == (4, n, 1)
    assert np.all(np.isfinite(flag))
    # tractable: a few conjugate-gradient iterations of the sparse lifted system (a
    # count, which does not depend on the machine as a wall time would)
    law = learner.axes[0]._law
    assert isinstance(law, NormOptimalILC)
    assert law.last_cg_iterations < 30


def test_periodic_norm_optimal_converges_monotonically_to_the_predicted_limit() -> None:
    plant = Servo()
    dt, n = plant.dt, 2000
    x_ref = breathing(n, dt)
    d = friction_disturbance(x_ref, dt, periodic=True)
    w = NormOptimalWeights(error=1.0, change=0.1, correction=1e-3)
    st = textbook(algorithm="norm-optimal", periodic=True, weights=w, blend_s=0.0,
                     guard=NO_BOUNDS)
    model = plant.model
    learner = ILCLearner(n, dt, st, n_axes=1, models=model)
    errors, _ = learning_trials(learner, x_ref, 15, lambda u: plant.periodic_response(u) + d)

    q = AxisLearner(n, dt, st).q
    rate = norm_optimal_rate_spectrum(model, n, q, w)
    rho = rate.max()
    assert rho < 0.1  # per-bin w_d / (|G|^2 + w_d) for this weighting: fast and monotone

    # Limit per DFT bin of Delta = Q (Delta + (conj(G) (e0 - G Delta) - w_s Delta) / D).
    freqs = np.fft.rfftfreq(n, dt)
    qk, gk = q.gain(freqs), model.circulant_spectrum(n)
    dk = w.error * np.abs(gk) ** 2 + w.change + w.correction
    e0 = np.fft.rfft(errors[0])
    delta_inf = (qk * w.error * np.conj(gk) * e0 / dk
                 / (1 - qk * (1 - (w.error * np.abs(gk) ** 2 + w.correction) / dk)))
    e_inf = np.fft.irfft(e0 - gk * delta_inf, n=n)
    dist = [np.linalg.norm(e - e_inf) for e in errors]
    for a, b in itertools.pairwise(dist):
        if a > 1e-6 * dist[0]:
            assert b <= (rho + 1e-3) * a
    rms = [np.sqrt(np.mean(e**2)) for e in errors]
    assert rms[1] < 0.12 * rms[0]
    assert rms[-1] == pytest.approx(np.sqrt(np.mean(e_inf**2)), rel=1e-3)
    assert rms[-1] < 0.03 * rms[0]


def test_nonperiodic_norm_optimal_converges_as_the_lifted_model_predicts() -> None:
    plant = Servo(dt=2e-3)
    dt, n = plant.dt, 750
    x_ref = trace(n, dt)
    d = friction_disturbance(x_ref, dt, periodic=False)
    w = NormOptimalWeights(error=1.0, change=0.1)
    st = textbook(algorithm="norm-optimal", periodic=False, weights=w, fade_in_s=0.2,
                     guard=NO_BOUNDS)
    model = plant.model
    learner = ILCLearner(n, dt, st, n_axes=1, models=model)
    replay = from_rest(plant)
    errors, _ = learning_trials(learner, x_ref, 15, lambda u: replay(u) + d)

    g = model.matrix(n)
    k = np.linalg.solve(w.error * g.T @ g + w.change * np.eye(n), w.error * g.T)
    f = AxisLearner(n, dt, st).shape(np.eye(n))[0]
    m = f @ (np.eye(n) - k @ g)
    # Monotone convergence of the correction in the 2-norm. (The slowest mode sits in the
    # last samples, whose correction the dead time hides from the trial's own error.)
    assert np.linalg.norm(m, 2) < 0.7
    delta_inf = np.linalg.solve(np.eye(n) - m, f @ k @ errors[0])
    e_inf = errors[0] - g @ delta_inf
    rms = [np.sqrt(np.mean(e**2)) for e in errors]
    assert rms[1] < 0.2 * rms[0]
    assert rms[-1] == pytest.approx(np.sqrt(np.mean(e_inf**2)), rel=1e-3)


def test_identified_fir_matches_the_plant_in_the_learning_band() -> None:
    plant = Servo()
    dt, n = plant.dt, 4000
    rng = np.random.default_rng(5)
    t = np.arange(n) * dt
    # one period of a multisine, 0.25 to 20 Hz, random phases
    freqs = np.arange(1, 81) / (n * dt)
    u = 1e-4 * np.sum(np.sin(2 * np.pi * freqs[:, None] * t + rng.uniform(0, 2 * np.pi, (80, 1))),
                      axis=0)
    y = plant.periodic_response(u) + 2e-6 * rng.standard_normal(n)
    fit = identify_fir(u, y, dt, periodic=True, memory_s=0.25)
    assert fit.fit_percent > 95.0
    band = np.linspace(0.25, 10.0, 40)
    g_true = plant.model.frequency_response(band)
    g_fit = fit.model.frequency_response(band)
    assert np.max(np.abs(g_fit - g_true) / np.abs(g_true)) < 0.02
    # non-periodic: the same signal as a replay from rest
    plant.reset()
    y = plant.run(u) + 2e-6 * rng.standard_normal(n)
    fit = identify_fir(u, y, dt, periodic=False, memory_s=0.25)
    g_fit = fit.model.frequency_response(band)
    # one record from rest carries the lowest line only once: a little less accurate there
    assert np.max(np.abs(g_fit - g_true) / np.abs(g_true)) < 0.03


def test_norm_optimal_with_an_identified_model_converges() -> None:
    """No model given: identified on trial 0, re-identified from the change on trial 1."""
    plant = Servo()
    dt, n = plant.dt, 2000
    x_ref = breathing(n, dt)
    d = friction_disturbance(x_ref, dt, periodic=True)
    rng = np.random.default_rng(7)
    st = textbook(algorithm="norm-optimal", periodic=True)
    learner = ILCLearner(n, dt, st, n_axes=1)
    errors, _ = learning_trials(learner, x_ref, 15, continuous(plant, x_ref, d, 2e-6, rng))
    rms = [np.sqrt(np.mean(e ** 2)) for e in errors]
    actions = [ev.action for ev in learner.events]
    assert actions.count("model") == 2
    model = learner.axes[0].model
    assert model is not None
    q = learner.axes[0].q
    robust = norm_optimal_rate_spectrum(model, n, q, st.weights, true_model=plant.model)
    assert robust.max() < 1.0  # the identified model keeps the true loop contracting
    assert max(rms[-5:]) < 0.03 * rms[0]
