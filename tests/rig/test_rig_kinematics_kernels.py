"""The compiled scalar kinematics agree with the vectorised numpy kinematics."""

from __future__ import annotations

import numpy as np
import pytest

from tumourmimic.rig import _kinematics_kernels as kk
from tumourmimic.rig import kinematics as kin
from tumourmimic.rig import load_rig

RIG = load_rig()
GEO = RIG.geometry
GV = kin.geometry_vector(GEO)


def random_workspace_points(n: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(RIG.workspace.lower_m, RIG.workspace.upper_m, size=(n, 3))


def test_geometry_vector_layout():
    assert GV.shape == (kk.N_GEOMETRY,)
    assert GV.dtype == np.float64
    assert GV[kk.GEO_ROD_HOME] == GEO.rod_length_home_m
    assert GV[kk.GEO_HOME + 2] == GEO.home_cylinder_position_m[2]
    assert GV[kk.GEO_LEVER + 1] == GEO.lever_arm_m[1]


def test_kernels_match_numpy():
    points = random_workspace_points(50)
    x_all = kin.cylinders_from_end_effector(points, GEO)
    phi_all = kin.t1(x_all, GEO)
    jac_all = kin.jacobian(x_all, GEO)
    out = np.empty(3)
    jac = np.empty((3, 3))
    f_ee = np.array([0.3, -1.47, 0.2])
    for r_ee, x_c, phi, j in zip(points, x_all, phi_all, jac_all, strict=True):
        kk.cylinders_from_sensors(GV, phi[0], phi[1], x_c[2], out)
        np.testing.assert_allclose(out, x_c, rtol=0, atol=1e-15)
        kk.joints_from_cylinders(GV, x_c, out)
        np.testing.assert_allclose(out, phi, rtol=0, atol=1e-14)
        kk.end_effector_from_cylinders(GV, x_c, out)
        np.testing.assert_allclose(out, r_ee, rtol=0, atol=1e-12)
        kk.end_effector_jacobian(GV, x_c, jac)
        np.testing.assert_allclose(jac, j, rtol=1e-12, atol=1e-14)
        kk.cylinder_forces_from_end_effector_force(GV, x_c, f_ee, out)
        np.testing.assert_allclose(out, j.T @ f_ee, rtol=1e-12, atol=1e-14)
        rates = np.diag(kin.t1_inverse_jacobian(phi, GEO))
        for i in (0, 1):
            assert kk.crank_rate(GV, i, phi[i]) == pytest.approx(rates[i], rel=1e-13)


def test_crank_angle_saturates_out_of_reach():
    a, r = GEO.base_distance_m[0], GEO.lever_arm_m[0]
    far = GEO.home_cylinder_position_m[0] + (a + r)  # far beyond a + r
    theta = kk.crank_angle(GV, 0, far)
    assert np.isfinite(theta)
    assert theta == np.pi - GEO.crank_angle_home_rad[0]
