"""Heuristic ILC: lead operator, automatic kappa, convergence as the lifted model predicts."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from ilc_testkit import (
    NO_BOUNDS,
    Servo,
    breathing,
    friction_disturbance,
    from_rest,
    learning_trials,
    textbook,
    trace,
)

from tumourmimic.learning import (
    AxisLearner,
    ILCLearner,
    estimate_delay,
    heuristic_rate_spectrum,
    lead_matrix,
    phase_lead,
)


def test_phase_lead_wraps_or_holds() -> None:
    e = np.arange(6.0)
    assert np.array_equal(phase_lead(e, 2, periodic=True), [2, 3, 4, 5, 0, 1])
    assert np.array_equal(phase_lead(e, 2, periodic=False), [2, 3, 4, 5, 5, 5])
    assert np.array_equal(lead_matrix(6, 2, periodic=True) @ e, phase_lead(e, 2, periodic=True))


@pytest.mark.parametrize("periodic", [True, False])
@pytest.mark.parametrize("delay", [0, 7, 23])
def test_estimated_delay_matches_a_pure_dead_time(periodic: bool, delay: int) -> None:
    dt = 1e-3
    n = 2000
    u = breathing(n, dt) if periodic else trace(n, dt)
    rng = np.random.default_rng(delay)
    if periodic:
        y = np.roll(u, delay)
    else:
        y = np.concatenate([np.full(delay, u[0]), u[: n - delay]])
    y = y + 2e-6 * rng.standard_normal(n)
    est = estimate_delay(u, y, dt, periodic=periodic)
    assert est.samples == delay
    assert est.fractional_samples == pytest.approx(delay, abs=0.3)
    assert est.correlation > 0.99


def test_estimated_delay_of_the_servo_is_its_group_delay() -> None:
    plant = Servo()
    n = 2000
    x_ref = breathing(n, plant.dt)
    y = plant.periodic_response(x_ref)
    est = estimate_delay(x_ref, y, plant.dt, periodic=True)
    assert est.seconds == pytest.approx(plant.group_delay_s, rel=0.05)


def test_periodic_heuristic_converges_monotonically_to_the_predicted_limit() -> None:
    plant = Servo()
    dt, n = plant.dt, 2000
    x_ref = breathing(n, dt)
    d = friction_disturbance(x_ref, dt, periodic=True)
    gamma = 0.5
    st = textbook(periodic=True, gamma=gamma, blend_s=0.0, guard=NO_BOUNDS)
    learner = ILCLearner(n, dt, st, n_axes=1)
    # each trial in periodic steady state (the exact circulant lifted model)
    errors, _ = learning_trials(learner, x_ref, 30, lambda u: plant.periodic_response(u) + d)
    kappa = learner.kappa[0]
    assert kappa is not None
    assert abs(kappa * dt - plant.group_delay_s) < 0.006  # lead within 6 ms of the delay

    # Monotone convergence condition on the lifted (circulant) model: the propagation
    # operator Q (I - gamma L G) is diagonal in the DFT; its 2-norm is the largest bin.
    model = plant.model
    q = AxisLearner(n, dt, st).q
    rate = heuristic_rate_spectrum(model, n, q, gamma, kappa)
    rho = rate.max()
    assert rho < 0.55
    # ... and it is the 2-norm of the dense matrix built from G, L and Q.
    nn = 400
    g = model.matrix(nn, periodic=True)
    qm = q(np.eye(nn))
    dense = qm @ (np.eye(nn) - gamma * lead_matrix(nn, kappa, periodic=True) @ g)
    small = heuristic_rate_spectrum(model, nn, q, gamma, kappa)
    assert np.linalg.norm(dense, 2) == pytest.approx(small.max(), rel=1e-6)

    # Predicted limit per DFT bin: e_inf = (1 - Q) e0 / (1 - Q + gamma Q L G).
    freqs = np.fft.rfftfreq(n, dt)
    qk = q.gain(freqs)
    lk = np.exp(2j * np.pi * freqs * kappa * dt)
    gk = model.circulant_spectrum(n)
    e0 = np.fft.rfft(errors[0])
    e_inf = np.fft.irfft((1 - qk) * e0 / (1 - qk + gamma * qk * lk * gk), n=n)

    dist = [np.linalg.norm(e - e_inf) for e in errors]
    # From trial 2 on kappa is final (refined once on the second update): from there the
    # distance to the limit contracts at least as fast as the theory says.
    for a, b in itertools.pairwise(dist[2:]):
        if a > 1e-3 * dist[0]:
            assert b <= (rho + 1e-3) * a
    rms = [np.sqrt(np.mean(e**2)) for e in errors]
    assert all(b < a for a, b in itertools.pairwise(rms[:9]))
    assert rms[-1] == pytest.approx(np.sqrt(np.mean(e_inf**2)), rel=1e-3)
    assert rms[-1] < 0.03 * rms[0]


def test_nonperiodic_heuristic_converges_as_the_lifted_model_predicts() -> None:
    plant = Servo(dt=2e-3)
    dt, n = plant.dt, 750
    x_ref = trace(n, dt)
    d = friction_disturbance(x_ref, dt, periodic=False)
    gamma = 0.5
    st = textbook(periodic=False, gamma=gamma, fade_in_s=0.2, guard=NO_BOUNDS)
    learner = ILCLearner(n, dt, st, n_axes=1)
    replay = from_rest(plant)
    errors, _ = learning_trials(learner, x_ref, 25, lambda u: replay(u) + d)
    kappa = learner.kappa[0]
    assert kappa is not None

    # Lifted model: lower-triangular Toeplitz G; the learner's filter chain F (Q, spline,
    # fade) is linear, so its matrix is the chain applied to the identity.
    g = plant.model.matrix(n)
    f = AxisLearner(n, dt, st).shape(np.eye(n))[0]
    lead = lead_matrix(n, kappa, periodic=False)
    m = f @ (np.eye(n) - gamma * lead @ g)
    norm = np.linalg.norm(m, 2)
    assert norm < 0.7  # monotone convergence of the correction in the 2-norm
    e0 = errors[0]
    delta_inf = np.linalg.solve(np.eye(n) - m, gamma * f @ lead @ e0)
    e_inf = e0 - g @ delta_inf
    rms = [np.sqrt(np.mean(e**2)) for e in errors]
    assert all(b < a for a, b in itertools.pairwise(rms[:7]))
    assert rms[-1] == pytest.approx(np.sqrt(np.mean(e_inf**2)), rel=1e-3)
    assert rms[-1] < 0.1 * rms[0]
