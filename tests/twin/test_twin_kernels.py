"""The compiled kernels against the numpy model and against the rig's kinematics."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tumourmimic.rig import _kinematics_kernels as kk
from tumourmimic.rig import kinematics
from tumourmimic.twin import NSTATE, equilibrium_state, load_forces, pack_params, state_derivative
from tumourmimic.twin import _kernels as k


def _random_state(rig, rng: np.random.Generator) -> np.ndarray:
    s = equilibrium_state(rig)
    for i, c in enumerate(rig.cylinders):
        s[i, k.X] = rng.uniform(-2e-5, c.stroke_m + 2e-5)      # includes the stops
        s[i, k.V] = rng.normal(0.0, 0.05)
        s[i, k.Z] = rng.uniform(-1, 1) * c.static_force_n / c.lugre_sigma0_n_m
        s[i, k.P_A] = rng.uniform(0.9e5, 3.3e5)                # incl. back flow to supply
        s[i, k.P_B] = rng.uniform(0.9e5, 3.3e5)
        s[i, k.SPOOL_A] = rng.uniform(-1, 1)
        s[i, k.SPOOL_B] = rng.uniform(-1, 1)
    return s


def test_kernel_rhs_equals_numpy_model(rig):
    rng = np.random.default_rng(5)
    p = pack_params(rig)
    out = np.empty((3, NSTATE))
    for trial in range(300):
        s = _random_state(rig, rng)
        if trial % 50 == 0:                      # the laminar region and exact balance
            s[:, k.P_A] = rig.pneumatics.supply_pressure_pa * (1 - rng.uniform(0, 2e-3))
        u = rng.uniform(-1.3, 1.3, 6)
        clamped = tuple(bool(b) for b in rng.random(3) < 0.2)
        pc = p.copy()
        for i in range(3):
            pc[k.cylinder_offset(i) + k.TC_CLAMPED] = float(clamped[i])
        k.rhs(s, u, pc, out)
        ref = state_derivative(s, u, rig, clamped=clamped)
        scale = np.maximum(np.abs(ref), 1e-300)
        np.testing.assert_allclose(out, ref, rtol=1e-9, atol=0, err_msg=str(scale.min()))


@settings(max_examples=60, deadline=None)
@given(st.floats(0.004, 0.046), st.floats(0.004, 0.046), st.floats(0.004, 0.046))
def test_gravity_load_is_minus_jacobian_transpose_weight(rig, x1, x2, x3):
    x = np.array([x1, x2, x3])
    weight = rig.load.payload_mass_kg * rig.load.gravity_m_s2 * np.asarray(
        rig.load.gravity_direction)
    expected = -kinematics.cylinder_forces_from_end_effector_force(x, weight, rig.geometry)
    got = np.array(k.gravity_loads(x1, x2, x3, pack_params(rig)))
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(load_forces(x, rig), expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("x", [0.0, 0.01, 0.025, 0.04, 0.05])
def test_kernel_slider_crank_is_the_rig_t1(rig, x):
    p = pack_params(rig)
    phi = kinematics.t1(np.array([x, x, x]), rig.geometry)
    for i in range(2):
        c, s, dphi = kk.crank_angle_at(p, k.G_KIN + kk.KN_CRANK + kk.N_CR * i, x)
        np.testing.assert_allclose(np.arctan2(s, c), phi[i], atol=1e-13)
        np.testing.assert_allclose(dphi, kinematics.t1_jacobian(np.array([x, x, x]),
                                                                rig.geometry)[i, i], rtol=1e-10)


def test_laminar_region_is_c1_and_monotone():
    for b in (0.2, 0.3, 0.5, 0.9, 0.999):
        r_l, c1, c2 = k.laminar_coefficients(b)
        w_l = 1 - r_l
        y = (r_l - b) / (1 - b)
        psi_l = np.sqrt(1 - y * y)
        np.testing.assert_allclose(c1 * w_l + c2 * w_l**2, psi_l, rtol=1e-12)
        np.testing.assert_allclose(c1 + 2 * c2 * w_l, y / (psi_l * (1 - b)), rtol=1e-10)
        w = np.linspace(0, w_l, 101)
        assert np.all(np.diff(c1 * w + c2 * w * w) > 0)


def test_stiff_sliding_steps_are_split_and_stay_accurate(rig_flat):
    # A piston slammed open loop reaches ~1 m/s, where sigma0 |v| / F_C * h > 1 at 0.1 ms:
    # the step is split, and halving the step changes the result by far less than 1 um.
    from tumourmimic.twin import simulate_valve_sequence

    u = np.zeros((60, 6))
    u[:, 4], u[:, 5] = 1.0, -1.0
    a = simulate_valve_sequence(rig_flat, u, 1e-3, step_s=1e-4, sensor_noise=False)
    b = simulate_valve_sequence(rig_flat, u, 1e-3, step_s=5e-5, sensor_noise=False)
    vmax = np.abs(a.states[:, 2, k.V]).max()
    c = rig_flat.cylinders[2]
    assert c.lugre_sigma0_n_m * vmax / c.coulomb_force_n * 1e-4 > k.BRISTLE_RATE_STEP_MAX
    assert np.all(np.isfinite(a.states))
    assert np.abs(a.states[:, 2, k.X] - b.states[:, 2, k.X]).max() < 1e-7
