"""Sensors of the twin: encoder and ADC quantisation, noise statistics, reproducibility."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from twin_helpers import no_leakage, valve_sequence

from tumourmimic.rig import kinematics
from tumourmimic.rig.ports import SENSOR_ALPHA, SENSOR_BETA, SENSOR_PRESSURE0, SENSOR_X3
from tumourmimic.twin import P_A, P_B, Twin, X, simulate_valve_sequence


def test_noise_free_readings_are_the_quantised_truth(rig):
    res = simulate_valve_sequence(rig, valve_sequence(300), 1e-3, sensor_noise=False)
    q_enc = 2 * math.pi / rig.sensors.encoder_counts_per_rev
    q_x = rig.sensors.position_resolution_m
    q_p = rig.sensors.pressure_resolution_pa
    phi = kinematics.t1(res.states[:, :, X], rig.geometry)      # the rig's own T1
    for col, true in ((SENSOR_ALPHA, phi[:, 0]), (SENSOR_BETA, phi[:, 1])):
        counts = res.sensors[:, col] / q_enc
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
        assert np.all(np.abs(res.sensors[:, col] - true) <= 0.5 * q_enc * (1 + 1e-9))
    assert np.ptp(res.sensors[:, SENSOR_ALPHA]) > 100 * q_enc       # the angle did move
    x3 = res.sensors[:, SENSOR_X3]
    np.testing.assert_allclose(x3 / q_x, np.round(x3 / q_x), atol=1e-6)
    assert np.all(np.abs(x3 - res.states[:, 2, X]) <= 0.5 * q_x * (1 + 1e-9))
    p_true = res.states[:, :, [P_A, P_B]].reshape(-1, 6)
    p_read = res.sensors[:, SENSOR_PRESSURE0:]
    np.testing.assert_allclose(p_read / q_p, np.round(p_read / q_p), atol=1e-6)
    assert np.all(np.abs(p_read - p_true) <= 0.5 * q_p * (1 + 1e-9))


def test_noise_statistics_match_the_datasheet_values(rig):
    # Many readings of a rig at rest (valves closed, no leakage: the truth stays put).
    twin = Twin(no_leakage(rig), seed=7)
    truth = twin.true_state
    readings = np.array([twin.advance(np.zeros(6), 1e-5) for _ in range(4000)])
    np.testing.assert_allclose(twin.true_state, truth, rtol=1e-12, atol=1e-15)
    sigma_x = rig.sensors.position_noise_m
    sigma_p = rig.sensors.pressure_noise_pa
    q_x, q_p = rig.sensors.position_resolution_m, rig.sensors.pressure_resolution_pa
    err_x = readings[:, SENSOR_X3] - truth[2, X]
    err_p = readings[:, SENSOR_PRESSURE0:] - truth[:, [P_A, P_B]].reshape(6)
    # Quantisation adds q^2 / 12 to the variance (Sheppard); 4000 samples: ~2 % std error.
    np.testing.assert_allclose(err_x.std(), math.sqrt(sigma_x**2 + q_x**2 / 12), rtol=0.06)
    np.testing.assert_allclose(err_p.std(axis=0), math.sqrt(sigma_p**2 + q_p**2 / 12),
                               rtol=0.06)
    assert abs(err_x.mean()) < 4 * sigma_x / math.sqrt(4000) + q_x / 2
    assert np.all(np.abs(err_p.mean(axis=0)) < 4 * sigma_p / math.sqrt(4000) + q_p / 2)
    # Independent channels.
    corr = np.corrcoef(err_p.T)
    assert np.abs(corr - np.eye(6)).max() < 0.1


def test_readings_are_reproducible_and_match_between_twin_and_sequence(rig):
    u = valve_sequence(1500)        # more samples than one block of pre-drawn noise
    res = simulate_valve_sequence(rig, u, 1e-3, seed=11)
    twin = Twin(rig, seed=11)
    readings = [twin.read_sensors()] + [twin.advance(uk, 1e-3) for uk in u]
    np.testing.assert_array_equal(np.array(readings), res.sensors)
    np.testing.assert_array_equal(twin.true_state, res.states[-1])
    other = simulate_valve_sequence(rig, u, 1e-3, seed=12)
    assert np.any(other.sensors[:, SENSOR_PRESSURE0:] != res.sensors[:, SENSOR_PRESSURE0:])
    np.testing.assert_array_equal(other.states, res.states)    # noise never feeds back


def test_read_sensors_repeats_the_latest_reading(rig):
    twin = Twin(rig, seed=3)
    first = twin.advance(np.zeros(6), 1e-3)
    np.testing.assert_array_equal(twin.read_sensors(), first)


def test_noise_scales_with_the_parameter(rig):
    quiet = replace(rig, sensors=replace(rig.sensors, pressure_noise_pa=0.0,
                                         position_noise_m=0.0))
    a = simulate_valve_sequence(quiet, valve_sequence(50), 1e-3, seed=1).sensors
    b = simulate_valve_sequence(quiet, valve_sequence(50), 1e-3, sensor_noise=False).sensors
    np.testing.assert_array_equal(a, b)
