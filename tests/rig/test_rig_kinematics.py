"""Kinematics T1, T2, their inverses, Jacobians and flag mapping, against independent checks."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.polynomial import Chebyshev

from tumourmimic.rig import kinematics as kin
from tumourmimic.rig import load_rig

RIG = load_rig()
GEO = RIG.geometry
WS = RIG.workspace


def workspace_points(n_max: int = 1) -> st.SearchStrategy[np.ndarray]:
    coord = [st.floats(lo, hi, allow_nan=False) for lo, hi in zip(WS.lower_m, WS.upper_m,
                                                                   strict=True)]
    point = st.tuples(*coord)
    if n_max == 1:
        return point.map(np.array)
    return st.lists(point, min_size=1, max_size=n_max).map(np.array)


def fd_jacobian(f, x, h=1e-6):
    cols = []
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


# ----------------------------------------------------------------------------- round trips


@settings(max_examples=200, deadline=None)
@given(workspace_points())
def test_end_effector_round_trip(r_ee):
    x_c = kin.cylinders_from_end_effector(r_ee, GEO)
    assert np.max(np.abs(kin.end_effector_from_cylinders(x_c, GEO) - r_ee)) < 1e-9


@settings(max_examples=100, deadline=None)
@given(workspace_points())
def test_t1_and_t2_round_trip_separately(r_ee):
    r03 = r_ee + np.array([0.0, 0.0, GEO.rod_length_home_m])
    phi = kin.t2_inverse(r03)
    assert np.max(np.abs(kin.t2(phi) - r03)) < 1e-9
    x_c = kin.t1_inverse(phi, GEO)
    phi_back = kin.t1(x_c, GEO)
    # angles times the lever arm: 1e-9 m at the crank
    assert np.max(np.abs((phi_back - phi) * np.array([0.12, 0.12, 1.0]))) < 1e-9
    assert np.max(np.abs(kin.t1_inverse(phi_back, GEO) - x_c)) < 1e-9


@settings(max_examples=30, deadline=None)
@given(workspace_points(n_max=20))
def test_vectorised_equals_pointwise(points):
    x_all = kin.cylinders_from_end_effector(points, GEO)
    x_one = np.array([kin.cylinders_from_end_effector(p, GEO) for p in points])
    np.testing.assert_allclose(x_all, x_one, rtol=0, atol=1e-15)
    j_all = kin.jacobian_inverse(points, GEO)
    assert j_all.shape == (len(points), 3, 3)
    np.testing.assert_allclose(j_all[0], kin.jacobian_inverse(points[0], GEO), atol=1e-15)


def test_home_pose():
    home = np.array(GEO.home_cylinder_position_m)
    np.testing.assert_allclose(kin.cylinders_from_end_effector(np.zeros(3), GEO), home,
                               atol=1e-15)
    np.testing.assert_allclose(kin.t1(home, GEO), [0.0, 0.0, GEO.rod_length_home_m],
                               atol=1e-15)
    np.testing.assert_allclose(kin.end_effector_from_cylinders(home, GEO), 0.0, atol=1e-15)


def test_t2_closed_form_point():
    alpha, beta, length = 0.1, -0.2, 0.13
    expected = length * np.array([np.sin(beta), -np.sin(alpha) * np.cos(beta),
                                  np.cos(alpha) * np.cos(beta)])
    np.testing.assert_allclose(kin.t2([alpha, beta, length]), expected, rtol=1e-15)


def test_slider_crank_law_of_cosines():
    # Cylinder length change from the triangle pivot - mount - rod end, written out.
    a, r, g0 = GEO.base_distance_m[0], GEO.lever_arm_m[0], GEO.crank_angle_home_rad[0]
    theta = 0.07
    s = np.sqrt(a**2 + r**2 - 2 * a * r * np.cos(theta + g0))
    s0 = np.sqrt(a**2 + r**2 - 2 * a * r * np.cos(g0))
    x = kin.t1_inverse([theta, 0.0, GEO.rod_length_home_m], GEO)
    assert x[0] == pytest.approx(s - s0 + GEO.home_cylinder_position_m[0], abs=1e-15)


def test_bad_shape_is_a_value_error():
    with pytest.raises(ValueError, match="shape"):
        kin.t2([1.0, 2.0])


# ----------------------------------------------------------------------------- Jacobians


@settings(max_examples=40, deadline=None)
@given(workspace_points())
def test_jacobians_match_finite_differences(r_ee):
    r03 = r_ee + np.array([0.0, 0.0, GEO.rod_length_home_m])
    phi = kin.t2_inverse(r03)
    x_c = kin.t1_inverse(phi, GEO)
    tol = dict(rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(kin.t2_jacobian(phi), fd_jacobian(kin.t2, phi), **tol)
    np.testing.assert_allclose(kin.t2_inverse_jacobian(r03),
                               fd_jacobian(kin.t2_inverse, r03), **tol)
    np.testing.assert_allclose(kin.t1_jacobian(x_c, GEO),
                               fd_jacobian(lambda x: kin.t1(x, GEO), x_c), **tol)
    np.testing.assert_allclose(kin.t1_inverse_jacobian(phi, GEO),
                               fd_jacobian(lambda p: kin.t1_inverse(p, GEO), phi), **tol)
    np.testing.assert_allclose(
        kin.jacobian(x_c, GEO),
        fd_jacobian(lambda x: kin.end_effector_from_cylinders(x, GEO), x_c), **tol)
    np.testing.assert_allclose(
        kin.jacobian_inverse(r_ee, GEO),
        fd_jacobian(lambda r: kin.cylinders_from_end_effector(r, GEO), r_ee), **tol)
    np.testing.assert_allclose(kin.jacobian(x_c, GEO) @ kin.jacobian_inverse(r_ee, GEO),
                               np.eye(3), atol=1e-12)


def test_transmission_ratio_at_home():
    j_inv = kin.jacobian_inverse(np.zeros(3), GEO)
    a, r = GEO.base_distance_m[0], GEO.lever_arm_m[0]
    # gamma0 = 90 deg: ds/dalpha = a r / sqrt(a^2 + r^2), d alpha / d AP = -1 / l_home
    ratio = a * r / np.hypot(a, r) / GEO.rod_length_home_m
    expected = np.array([[0.0, -ratio, 0.0], [ratio, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(j_inv, expected, atol=1e-14)


@settings(max_examples=30, deadline=None)
@given(workspace_points(), st.tuples(*[st.floats(-5.0, 5.0)] * 3).map(np.array))
def test_cylinder_forces_by_virtual_work(r_ee, f_ee):
    x_c = kin.cylinders_from_end_effector(r_ee, GEO)
    f_cyl = kin.cylinder_forces_from_end_effector_force(x_c, f_ee, GEO)
    dx = np.array([1e-7, -2e-7, 1.5e-7])
    dr = kin.end_effector_from_cylinders(x_c + dx, GEO) - kin.end_effector_from_cylinders(
        x_c - dx, GEO)
    assert f_cyl @ (2 * dx) == pytest.approx(f_ee @ dr, rel=1e-6, abs=1e-12)


# ----------------------------------------------------------------------------- flags

OMEGA = 2 * np.pi / 4.0  # rad/s, a 4 s breathing period
AMP = np.array([9e-3, 9.5e-3, 19e-3])  # m, inside the default box
FREQ = np.array([1.0, 2.0, 1.0]) * OMEGA
PHASE = np.array([0.4, 1.0, -0.3])


def path_flag(t: np.ndarray) -> np.ndarray:
    """Analytic flag of a smooth 3-D path through the workspace, shape (4, N, 3)."""
    t = np.asarray(t, dtype=float)[..., None]
    return np.stack([AMP * FREQ**k * np.sin(FREQ * t + PHASE + k * np.pi / 2)
                     for k in range(4)])


def test_path_stays_in_workspace():
    assert np.all(kin.workspace_contains(RIG, path_flag(np.linspace(0, 4, 401))[0]))


def test_flag_position_and_velocity_rows():
    r_flag = path_flag(np.linspace(0.0, 4.0, 57))
    x_flag = kin.cylinder_flag_from_end_effector(r_flag, GEO)
    assert x_flag.shape == r_flag.shape
    np.testing.assert_allclose(x_flag[0], kin.cylinders_from_end_effector(r_flag[0], GEO),
                               atol=1e-15)
    velocity = np.einsum("nij,nj->ni", kin.jacobian_inverse(r_flag[0], GEO), r_flag[1])
    np.testing.assert_allclose(x_flag[1], velocity, atol=1e-14)


def test_flag_matches_finite_differences_of_mapped_positions():
    t = np.linspace(0.0, 4.0, 41)
    x_flag = kin.cylinder_flag_from_end_effector(path_flag(t), GEO)
    h = 2e-3

    def pos(tt):
        return kin.cylinders_from_end_effector(path_flag(tt)[0], GEO)

    f = {k: pos(t + k * h) for k in (-3, -2, -1, 1, 2, 3)}
    # sixth-order central stencils
    vel = (-f[-3] + 9 * f[-2] - 45 * f[-1] + 45 * f[1] - 9 * f[2] + f[3]) / (60 * h)
    acc = (2 * f[-3] - 27 * f[-2] + 270 * f[-1] - 490 * pos(t) + 270 * f[1] - 27 * f[2]
           + 2 * f[3]) / (180 * h**2)
    jerk = (f[-3] - 8 * f[-2] + 13 * f[-1] - 13 * f[1] + 8 * f[2] - f[3]) / (8 * h**3)
    np.testing.assert_allclose(x_flag[1], vel, rtol=0, atol=1e-10)
    np.testing.assert_allclose(x_flag[2], acc, rtol=0, atol=1e-8)
    np.testing.assert_allclose(x_flag[3], jerk, rtol=0, atol=1e-6)
    assert np.max(np.abs(x_flag[3])) > 0.1  # the check is not vacuous: jerk ~ 0.5 m/s^3


def test_flag_matches_spectral_differentiation():
    # Chebyshev interpolation of the mapped positions, differentiated analytically.
    t_lo, t_hi = 0.3, 2.3
    t = np.linspace(t_lo + 0.1, t_hi - 0.1, 25)
    x_flag = kin.cylinder_flag_from_end_effector(path_flag(t), GEO)
    for i in range(3):
        cheb = Chebyshev.interpolate(
            lambda tt, i=i: kin.cylinders_from_end_effector(path_flag(tt)[0], GEO)[:, i],
            deg=40, domain=[t_lo, t_hi])
        for k, atol in ((1, 1e-12), (2, 1e-10), (3, 1e-8)):
            np.testing.assert_allclose(x_flag[k][:, i], cheb.deriv(k)(t), rtol=0, atol=atol)


@settings(max_examples=60, deadline=None)
@given(workspace_points(), st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9))
def test_flag_forward_inverts_flag_mapping(r_ee, derivs):
    r_flag = np.concatenate([r_ee[None], np.reshape(derivs, (3, 3)) * [[0.1], [1.0], [10.0]]])
    x_flag = kin.cylinder_flag_from_end_effector(r_flag, GEO)
    back = kin.end_effector_flag_from_cylinders(x_flag, GEO)
    np.testing.assert_allclose(back, r_flag, rtol=0, atol=1e-11)


def test_forward_flag_matches_finite_differences():
    t = np.linspace(0.0, 4.0, 21)
    h = 1e-5

    def x_path(tt):
        return kin.cylinder_flag_from_end_effector(path_flag(tt), GEO)

    x_flag = x_path(t)
    r_flag = kin.end_effector_flag_from_cylinders(x_flag, GEO)
    np.testing.assert_allclose(r_flag, path_flag(t), atol=1e-11)
    r_plus = kin.end_effector_flag_from_cylinders(x_path(t + h), GEO)
    r_minus = kin.end_effector_flag_from_cylinders(x_path(t - h), GEO)
    for k in range(3):
        np.testing.assert_allclose(r_flag[k + 1], (r_plus[k] - r_minus[k]) / (2 * h),
                                   atol=1e-8)


def test_flag_of_lower_order_and_single_sample():
    r_flag = path_flag(np.array([0.7]))
    full = kin.cylinder_flag_from_end_effector(r_flag, GEO)
    two = kin.cylinder_flag_from_end_effector(r_flag[:2], GEO)
    np.testing.assert_allclose(two, full[:2], atol=0)
    single = kin.cylinder_flag_from_end_effector(r_flag[:, 0, :], GEO)
    assert single.shape == (4, 3)
    np.testing.assert_allclose(single, full[:, 0, :], atol=0)
    with pytest.raises(ValueError, match="shape"):
        kin.cylinder_flag_from_end_effector(np.zeros((5, 2, 3)), GEO)


def test_flag_at_rest_has_zero_derivatives():
    r_flag = np.zeros((4, 1, 3))
    r_flag[0, 0] = [5e-3, -4e-3, 12e-3]
    x_flag = kin.cylinder_flag_from_end_effector(r_flag, GEO)
    np.testing.assert_array_equal(x_flag[1:], 0.0)
