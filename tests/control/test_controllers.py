"""Controller classes and kernels: shapes, reset at rest, antagonistic PID, many steps."""

from __future__ import annotations

import numba as nb
import numpy as np
import pytest

from tumourmimic.control.cascaded import D_F_U, D_P_D, N_DIAG, CascadedController
from tumourmimic.control.identification import nominal_valve_map
from tumourmimic.control.parameters import load_controller_params
from tumourmimic.control.pid import PIDController
from tumourmimic.rig.kinematics import t1


def _sensors_at_rest(nominal, x_c):
    # chamber pressures of zero net force on the shipped profile's pressure level:
    # A_A p_A - A_B p_B = p_0 (A_A - A_B) and A_A p_A + A_B p_B = (A_A + A_B) (p_0 + level)
    p_0 = nominal.pneumatics.ambient_pressure_pa
    level = p_0 + load_controller_params().cascaded.pressure_level_pa
    phi = t1(np.asarray(x_c), nominal.geometry)
    s = np.empty(9)
    s[0], s[1], s[2] = phi[0], phi[1], x_c[2]
    for i, c in enumerate(nominal.cylinders):
        a, b = c.area_a_m2, c.area_b_m2
        p_a = ((a + b) * level + p_0 * (a - b)) / (2.0 * a)
        s[3 + 2 * i] = p_a
        s[4 + 2 * i] = (a * p_a - p_0 * (a - b)) / b
    return s


@pytest.fixture(scope="module")
def cascaded(nominal):
    return CascadedController(nominal, nominal_valve_map(nominal))


def _reset_at_home(controller, nominal, offset=0.0):
    """Reset ``controller`` at rest at home: its sensors, a reference ``offset`` (m) away."""
    x = np.asarray(nominal.geometry.home_cylinder_position_m)
    s = _sensors_at_rest(nominal, x)
    controller.reset(s)
    ref = np.zeros((4, 3))
    ref[0] = x + offset
    return s, ref


def test_cascaded_holds_still_at_rest(cascaded, nominal):
    s, ref = _reset_at_home(cascaded, nominal)
    for _ in range(20):
        u = cascaded.step(s, ref)
    assert u.shape == (6,) and np.all(np.abs(u) <= 1.0)
    assert cascaded.diag.shape == (N_DIAG,)
    # at rest on the reference with balanced pressures: no disturbance, pressures kept
    np.testing.assert_allclose(cascaded.diag[D_F_U:D_F_U + 3], 0.0, atol=1e-6)
    np.testing.assert_allclose(cascaded.diag[D_P_D:D_P_D + 6], s[3:], rtol=0.05)


def test_cascaded_pushes_towards_the_reference(cascaded, nominal):
    s, ref = _reset_at_home(cascaded, nominal, 1e-3)  # every cylinder 1 mm further out
    cascaded.step(s, ref)
    p_d = cascaded.diag[D_P_D:D_P_D + 6]
    assert np.all(p_d[0::2] > s[3::2]) and np.all(p_d[1::2] < s[4::2])


def test_pid_drives_valves_antagonistically(nominal):
    pid = PIDController(nominal)
    s, ref = _reset_at_home(pid, nominal, np.array([1e-3, -1e-3, 0.5e-3]))
    u = pid.step(s, ref)
    np.testing.assert_allclose(u[1::2], -u[0::2])
    assert u[0] > 0 and u[2] < 0 and u[4] > 0


def test_bad_shapes_are_refused(cascaded):
    with pytest.raises(ValueError):
        cascaded.step(np.zeros(8), np.zeros((4, 3)))
    with pytest.raises(ValueError):
        cascaded.step(np.zeros(9), np.zeros((3, 3)))


# not cached: it takes the kernel as a first-class function argument (see bench._step_loop)
@nb.njit(cache=False)
def _loop(kernel, n, state, params, table, sensors, ref, u, diag):
    for k in range(n):
        sensors[3] = 2.0e5 + 50.0 * (k % 5)
        kernel(state, params, table, sensors, ref, u, diag)


def test_many_compiled_steps_stay_finite_and_bounded(cascaded, nominal):
    """20 000 steps from a compiled loop (as the bench times them: ``tumourmimic bench``,
    ``controller_step_us``) at rest at home, one pressure reading stepping through a
    200 Pa sawtooth: the inputs stay within [-1, 1] and the state (observers, integrators,
    filters) stays finite."""
    s, ref = _reset_at_home(cascaded, nominal)
    u, diag = np.zeros(6), np.zeros(N_DIAG)
    args = (cascaded.state, cascaded.param_vector, cascaded.table, s, ref, u, diag)
    _loop(cascaded.kernel, 20000, *args)
    assert np.all(np.abs(u) <= 1.0) and np.isfinite(cascaded.state).all()
