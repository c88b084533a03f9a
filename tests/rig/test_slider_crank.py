"""The slider-crank law against the triangle it describes, and its one source in both forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tumourmimic.rig import _kinematics_kernels as kk
from tumourmimic.rig import load_rig
from tumourmimic.rig import slider_crank as sc

RNG = np.random.default_rng(11)
A = RNG.uniform(0.02, 0.2, 200)
R = RNG.uniform(0.01, 0.1, 200)
GAMMA = RNG.uniform(0.05, math.pi - 0.05, 200)


def test_length_is_the_distance_from_base_to_crank_pin():
    # base point at (a, 0), crank pin at r (cos gamma, sin gamma) around the pivot
    dist = np.hypot(A - R * np.cos(GAMMA), R * np.sin(GAMMA))
    s = sc.crank_length(A, R, np.cos(GAMMA))
    np.testing.assert_allclose(s, dist, rtol=1e-14)
    # and the cosine inverts it
    np.testing.assert_allclose(sc.crank_cosine(A, R, dist), np.cos(GAMMA), rtol=0, atol=1e-12)


def test_home_length_and_piston_shift():
    geo = load_rig().geometry
    for i in (0, 1):
        a, r, g0, s_home, x_home = sc.crank_constants(geo, i)
        assert s_home == pytest.approx(math.hypot(a - r * math.cos(g0), r * math.sin(g0)),
                                       rel=1e-14)
        assert x_home == geo.home_cylinder_position_m[i]
        s = sc.cylinder_length(x_home + 0.01, s_home, x_home)
        assert s == pytest.approx(s_home + 0.01, abs=1e-15)
        assert sc.piston_position(s, s_home, x_home) == pytest.approx(x_home + 0.01, abs=1e-15)


def test_compiled_and_numpy_forms_are_the_same_arithmetic():
    # one source: the numba-compiled function gives the same bits as numpy over arrays
    cos_g = np.cos(GAMMA)
    s = sc.crank_length(A, R, cos_g)
    c = sc.crank_cosine(A, R, s)
    for k in range(A.size):
        assert kk._crank_length(A[k], R[k], cos_g[k]) == s[k]
        assert kk._crank_cosine(A[k], R[k], s[k]) == c[k]
        assert kk._crank_sine_squared(c[k]) == sc.crank_sine_squared(c)[k]
