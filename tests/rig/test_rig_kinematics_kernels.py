"""The compiled slider-crank kernels agree with the vectorised numpy kinematics."""

from __future__ import annotations

import numpy as np
import pytest

from tumourmimic.rig import _kinematics_kernels as kk
from tumourmimic.rig import kinematics as kin
from tumourmimic.rig import load_rig

RIG = load_rig()
GEO = RIG.geometry
P = np.full(kk.N_KN, np.nan)
kk.pack_kinematics(GEO, P, 0)
CRANKS = [kk.KN_CRANK + kk.N_CR * i for i in range(2)]


def random_workspace_points(n: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(RIG.workspace.lower_m, RIG.workspace.upper_m, size=(n, 3))


def test_pack_fills_every_slot():
    assert np.isfinite(P).all()
    assert P[kk.KN_ROD_HOME] == GEO.rod_length_home_m
    assert P[kk.KN_X3_HOME] == GEO.home_cylinder_position_m[2]
    assert P[CRANKS[1] + kk.CR_R] == GEO.lever_arm_m[1]


def test_kernels_match_numpy():
    points = random_workspace_points(50)
    x_all = kin.cylinders_from_end_effector(points, GEO)
    phi_all = kin.t1(x_all, GEO)
    t1_jac = kin.t1_jacobian(x_all, GEO)
    for x_c, phi, dj in zip(x_all, phi_all, t1_jac, strict=True):
        for i in (0, 1):
            assert kk.crank_position(P, CRANKS[i], phi[i]) == pytest.approx(x_c[i], abs=1e-15)
            c, s, dphi = kk.crank_angle_at(P, CRANKS[i], x_c[i])
            assert np.arctan2(s, c) == pytest.approx(phi[i], abs=1e-14)
            assert dphi == pytest.approx(dj[i, i], rel=1e-10)


def test_crank_angle_saturates_out_of_reach():
    a, r = GEO.base_distance_m[0], GEO.lever_arm_m[0]
    far = GEO.home_cylinder_position_m[0] + (a + r)  # far beyond a + r
    c, s, dphi = kk.crank_angle_at(P, CRANKS[0], far)
    assert np.isfinite([c, s, dphi]).all()
    # theta = pi: the rod angle pi - gamma0
    assert np.arctan2(s, c) == pytest.approx(np.pi - GEO.crank_angle_home_rad[0], abs=1e-6)
