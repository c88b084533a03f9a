"""Cell Kalman filter of the encoder cylinders: accuracy from quantised readings, no load
offset, never outside the measured cell, compiled kernel == numpy reference, and the
cascaded controller wiring (the setting selects it for cylinders 1 and 2 only)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tumourmimic.control import _kernels as ck
from tumourmimic.control.cascaded import CascadedController, pack_cascaded_params
from tumourmimic.control.identification import nominal_valve_map
from tumourmimic.control.observer import (
    cell_filter_noise,
    cell_kalman_reference,
    cell_quantum_m,
    observer_gain,
)
from tumourmimic.control.parameters import load_controller_params, parse_controller_toml
from tumourmimic.errors import ControllerParameterError
from tumourmimic.rig import _kinematics_kernels as kk
from tumourmimic.rig._kinematics_kernels import pack_kinematics

MASS, DT = 0.25, 1e-3
CRANK1 = ck.CP_KIN + kk.KN_CRANK  # the slider-crank of cylinder 1
AREA_A, AREA_B = 2.01e-4, 1.73e-4


def _setup(nominal, force_noise: float = 3.0):
    params = np.zeros(ck.NPARAM)
    pack_kinematics(nominal.geometry, params, ck.CP_KIN)
    quantum = 2.0 * math.pi / nominal.sensors.encoder_counts_per_rev
    q_x = cell_quantum_m(nominal.geometry, 0, quantum)
    noise = cell_filter_noise(MASS, DT, AREA_A, AREA_B, nominal.sensors.pressure_noise_pa,
                              force_noise, 1e-6, q_x, 1000.0)
    o = ck.CP_CYL
    params[o + ck.CC_KF_QV:o + ck.CC_KF_QV + 6] = noise
    return params, quantum, q_x, noise


def _angle(params, x: float) -> float:
    # exact inverse of the slider-crank x_C(theta) of cylinder 1 (the kernels' T1^-1)
    a, r = params[CRANK1 + kk.CR_A], params[CRANK1 + kk.CR_R]
    s = x - params[CRANK1 + kk.CR_X_HOME] + params[CRANK1 + kk.CR_S_HOME]
    return math.acos((a * a + r * r - s * s) / (2.0 * a * r)) - params[CRANK1 + kk.CR_GAMMA0]


def _track(nominal, motion, load, n=6000, force_noise=3.0):
    """Feed exactly sampled motion (force held over each sample) through the cell filter,
    the linear 145 Hz observer and the plain reading; errors after the first second."""
    params, quantum, q_x, noise = _setup(nominal, force_noise)
    st = np.zeros(ck.NSTATE)
    j, c = ck.CT_CYL + ck.CS_X_HAT, ck.CT_CYL + ck.CS_P_XX
    lin = np.zeros(3)
    gain = observer_gain(MASS, DT, 145.0)
    x0 = params[CRANK1 + kk.CR_X_HOME]
    rows = []
    theta_prev = None
    for k in range(n):
        x = motion(k * DT)
        v, _ = motion(k * DT, d=True)
        acc_prev = motion((k - 1) * DT, dd=True)
        theta = quantum * math.floor(_angle(params, x0 + x) / quantum + 0.5)
        y = kk.crank_position(params, CRANK1, theta)
        force_prev = MASS * acc_prev + load
        if theta_prev is None:
            st[j:j + 3] = (y, 0.0, 0.0)
            st[c] = noise[3]
            st[c + 5] = noise[4]
            lin[:] = (y, 0.0, 0.0)
        else:
            ck.cell_kalman_update(st, j, c, theta, theta_prev, params, CRANK1, quantum,
                                  force_prev, DT, 1.0 / MASS, ck.CP_CYL)
            ck.observer_update(lin, 0, y, force_prev, DT, 1.0 / MASS, *gain)
        lo = kk.crank_position(params, CRANK1, theta - 0.5 * quantum)
        hi = kk.crank_position(params, CRANK1, theta + 0.5 * quantum)
        theta_prev = theta
        rows.append((st[j] - x0 - x, st[j + 1] - v, st[j + 2] - load, lin[0] - x0 - x,
                     lin[1] - v, y - x0 - x, st[j] - lo, hi - st[j]))
    return np.array(rows)[1000:], q_x


def _sine(amp, f_hz):
    w = 2.0 * math.pi * f_hz

    def motion(t, d=False, dd=False):
        if dd:
            return -amp * w * w * math.sin(w * t)
        if d:
            return amp * w * math.cos(w * t), -amp * w * w * math.sin(w * t)
        return amp * math.sin(w * t)
    return motion


def _constant_acceleration(a0, v0):
    def motion(t, d=False, dd=False):
        if dd:
            return a0
        if d:
            return v0 + a0 * t, a0
        return v0 * t + 0.5 * a0 * t * t
    return motion


def test_quantum_of_the_default_rig(nominal):
    quantum = 2.0 * math.pi / nominal.sensors.encoder_counts_per_rev
    q_x = cell_quantum_m(nominal.geometry, 0, quantum)
    # a r / sqrt(a^2 + r^2) q_theta for the home crank angle pi/2: 150 * 120 / 192.1 mm
    assert q_x == pytest.approx(0.150 * 0.120 / math.hypot(0.150, 0.120) * quantum, rel=1e-6)
    assert 14e-6 < q_x < 15.5e-6


def test_tracks_a_sine_from_quantised_readings_better_than_the_cell(nominal):
    """1 mm, 0.25 Hz sine (reversals included) with a 2 N load: the cell filter's position
    error is well under the reading's q/sqrt(12), the velocity error under a fifth of the
    linear observer's, and the estimate never leaves the measured cell."""
    e, q_x = _track(nominal, _sine(1e-3, 0.25), load=2.0)
    rms = np.sqrt(np.mean(e**2, axis=0))
    assert rms[5] == pytest.approx(q_x / math.sqrt(12.0), rel=0.1)   # the reading itself
    assert rms[0] < 0.4 * q_x / math.sqrt(12.0)
    assert rms[1] < 0.2 * rms[4]
    assert abs(np.mean(e[:, 0])) < 0.5e-6                               # no lag / offset
    assert np.min(e[:, 6]) >= -1e-15 and np.min(e[:, 7]) >= -1e-15      # inside the cell


def test_constant_acceleration_without_lag(nominal):
    """From rest at 0.5 mm/s^2 for 3 s (2.25 mm, ending at 1.5 mm/s, a breathing speed):
    position error well under q/sqrt(12) (the edge timing is good to about v T / sqrt(12),
    under 0.5 um here), no systematic lag (mean error under 0.3 um) and a velocity error
    under a tenth of the linear observer's."""
    e, q_x = _track(nominal, _constant_acceleration(0.0005, 0.0), load=0.0, n=3000)
    assert np.sqrt(np.mean(e[:, 0] ** 2)) < 0.3 * q_x / math.sqrt(12.0)
    assert abs(np.mean(e[:, 0])) < 0.3e-6
    assert np.sqrt(np.mean(e[:, 1] ** 2)) < 0.1 * np.sqrt(np.mean(e[:, 4] ** 2))


def test_constant_load_without_offset(nominal):
    """A 2.5 N load on a mass in slow sinusoidal motion, F_U started at 0: the estimate
    converges to the load within 1 % and stays there."""
    e, _ = _track(nominal, _sine(0.5e-3, 0.5), load=2.5)
    assert np.max(np.abs(e[:, 2])) < 0.025
    assert abs(np.mean(e[:, 2])) < 0.005


def test_kernel_matches_the_numpy_reference(nominal):
    params, quantum, _, noise = _setup(nominal, 30.0)
    rng = np.random.default_rng(3)
    st = np.zeros(ck.NSTATE)
    j, c = ck.CT_CYL + ck.CS_X_HAT, ck.CT_CYL + ck.CS_P_XX
    x0 = params[CRANK1 + kk.CR_X_HOME]
    st[j:j + 3] = (x0, 0.0, 0.0)
    st[c], st[c + 5] = noise[3], noise[4]
    est, cov = st[j:j + 3].copy(), np.diag([noise[3], 0.0, noise[4]])
    theta_prev = 0.0
    counts = np.cumsum(rng.integers(-1, 2, 300) * (rng.random(300) < 0.3))
    for n in counts:
        theta = n * quantum
        force = rng.normal(0.0, 0.5)
        lo = kk.crank_position(params, CRANK1, theta - 0.5 * quantum)
        hi = kk.crank_position(params, CRANK1, theta + 0.5 * quantum)
        edge = None if theta == theta_prev else (lo if theta > theta_prev else hi)
        est, cov = cell_kalman_reference(est, cov, (lo, hi), edge, force, MASS, DT, noise[0],
                                         noise[1], noise[2], noise[5])
        ck.cell_kalman_update(st, j, c, theta, theta_prev, params, CRANK1, quantum, force,
                              DT, 1.0 / MASS, ck.CP_CYL)
        theta_prev = theta
        np.testing.assert_allclose(st[j:j + 3], est, rtol=1e-9, atol=1e-12)
        packed = st[c:c + 6]
        np.testing.assert_allclose(packed, cov[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]],
                                   rtol=1e-7, atol=1e-18)


def test_setting_selects_the_cell_filter_for_the_encoder_cylinders_only(nominal):
    linear = load_controller_params()
    cell = linear.with_cascaded(encoder_observer="cell", friction_observer="off")
    p_lin = pack_cascaded_params(nominal, linear)
    p_cell = pack_cascaded_params(nominal, cell)
    flags = [p_cell[ck.CP_CYL + ck.N_CC * i + ck.CC_QUANTISED] for i in range(3)]
    assert flags == [1.0, 1.0, 0.0]
    assert all(p_lin[ck.CP_CYL + ck.N_CC * i + ck.CC_QUANTISED] == 0.0 for i in range(3))
    assert p_cell[ck.CP_ENC_QUANTUM] == pytest.approx(2 * math.pi / 40000)
    # the controller runs with it: at rest on the reference it holds still
    ctrl = CascadedController(nominal, nominal_valve_map(nominal), cell)
    x = np.asarray(nominal.geometry.home_cylinder_position_m)
    s = np.zeros(9)
    s[2] = x[2]
    for i, cyl in enumerate(nominal.cylinders):
        s[3 + 2 * i] = 2.0e5
        ambient = 1e5 * (cyl.area_a_m2 - cyl.area_b_m2)
        s[4 + 2 * i] = (cyl.area_a_m2 * 2.0e5 - ambient) / cyl.area_b_m2
    ctrl.reset(s)
    ref = np.zeros((4, 3))
    ref[0] = x
    for _ in range(50):
        ctrl.step(s, ref)
    np.testing.assert_allclose(ctrl.diag[ck.D_X_HAT:ck.D_X_HAT + 3], x, atol=1e-5)
    np.testing.assert_allclose(ctrl.diag[ck.D_F_U:ck.D_F_U + 3], 0.0, atol=0.05)


def test_bad_encoder_observer_names_the_key():
    from importlib import resources

    text = resources.files("tumourmimic").joinpath("data", "controller.toml").read_text()
    bad = text.replace('encoder_observer = "linear"', 'encoder_observer = "magic"')
    assert bad != text
    with pytest.raises(ControllerParameterError, match=r"cascaded\.encoder_observer"):
        parse_controller_toml(bad, "x.toml")
