"""Disturbance observer: pole placement and convergence to a constant load."""

from __future__ import annotations

import math

import numpy as np

from tumourmimic.control.observer import error_dynamics, observer_gain, observer_update

MASS, DT, F_OBS = 0.25, 1e-3, 100.0


def test_error_dynamics_has_the_triple_pole():
    gain = observer_gain(MASS, DT, F_OBS)
    z = math.exp(-2 * math.pi * F_OBS * DT)
    a = error_dynamics(MASS, DT, gain)
    # (A - z I)^3 = 0 for a triple eigenvalue z (characteristic polynomial (s - z)^3)
    np.testing.assert_allclose(np.linalg.matrix_power(a - z * np.eye(3), 3), 0.0, atol=1e-9)


def test_constant_load_is_estimated_without_offset():
    """A mass with a constant 2.5 N load, driven by a known sinusoidal force.

    The exact sampled motion (force held over each sample) feeds the observer with a
    position quantised to 1 um; after 0.1 s (10 observer time constants) the load estimate
    is within 1 % and the velocity estimate within 1 mm/s.
    """
    load = 2.5
    gain = observer_gain(MASS, DT, F_OBS)
    est = np.array([0.0, 0.0, 0.0])
    x, v = 0.0, 0.0
    force_prev = 0.0
    errs = []
    for k in range(400):
        y = round(x / 1e-6) * 1e-6
        observer_update(est, 0, y, force_prev, DT, 1.0 / MASS, *gain)
        errs.append((est[2] - load, est[1] - v))
        force = load + 0.8 * math.sin(2 * math.pi * 3.0 * k * DT)
        acc = (force - load) / MASS
        x += v * DT + 0.5 * acc * DT * DT
        v += acc * DT
        force_prev = force
    errs = np.array(errs)
    assert np.max(np.abs(errs[100:, 0])) < 0.01 * load
    assert np.max(np.abs(errs[100:, 1])) < 1e-3
