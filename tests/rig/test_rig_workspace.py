"""The workspace box against the strokes: default rig fits, broken rigs name the key."""

from __future__ import annotations

import numpy as np
import pytest

from tumourmimic.errors import RigParameterError
from tumourmimic.rig import kinematics as kin
from tumourmimic.rig import load_rig


def test_default_workspace_fits_with_margin(rig):
    ws = rig.workspace
    assert ws.lower_m[0] <= -10e-3 and ws.upper_m[0] >= 10e-3  # LR +-10 mm
    assert ws.lower_m[1] <= -10e-3 and ws.upper_m[1] >= 10e-3  # AP +-10 mm
    assert ws.lower_m[2] <= -20e-3 and ws.upper_m[2] >= 20e-3  # CC +-20 mm
    kin.check_workspace_inside_strokes(rig)
    ranges = kin.cylinder_ranges(rig)
    for i, (lo, hi) in enumerate(ranges):
        assert lo >= ws.stroke_margin_m
        assert hi <= rig.cylinders[i].stroke_m - ws.stroke_margin_m
    # CC +-20 mm maps one to one onto cylinder 3; the corners add |r| - z
    corner = np.hypot(np.hypot(10e-3, 10e-3), rig.geometry.rod_length_home_m + 20e-3)
    assert ranges[2, 1] == pytest.approx(
        corner - rig.geometry.rod_length_home_m + rig.geometry.home_cylinder_position_m[2])
    assert ranges[2, 0] == pytest.approx(rig.geometry.home_cylinder_position_m[2] - 20e-3)


def test_ranges_are_exact_over_the_box(rig):
    rng = np.random.default_rng(11)
    ws = rig.workspace
    points = rng.uniform(ws.lower_m, ws.upper_m, size=(20000, 3))
    x = kin.cylinders_from_end_effector(points, rig.geometry)
    ranges = kin.cylinder_ranges(rig)
    assert np.all(x >= ranges[:, 0] - 1e-15)
    assert np.all(x <= ranges[:, 1] + 1e-15)
    # and a finer grid over the box reaches no further
    fine = np.stack(np.meshgrid(*[np.linspace(lo, hi, 41) for lo, hi in
                                  zip(ws.lower_m, ws.upper_m, strict=True)], indexing="ij"),
                    axis=-1).reshape(-1, 3)
    xf = kin.cylinders_from_end_effector(fine, rig.geometry)
    np.testing.assert_allclose(xf.min(axis=0), ranges[:, 0], atol=1e-15)
    np.testing.assert_allclose(xf.max(axis=0), ranges[:, 1], atol=1e-15)


def test_workspace_contains(rig):
    assert kin.workspace_contains(rig, np.zeros(3)) is True
    assert kin.workspace_contains(rig, [0.0, 0.0, 25e-3]) is False
    inside = kin.workspace_contains(rig, [[0.0, 0.0, 0.0], [10e-3, -10e-3, 20e-3],
                                          [0.0, 10.1e-3, 0.0]])
    np.testing.assert_array_equal(inside, [True, True, False])


def test_too_short_stroke_names_the_stroke(rig_file):
    with pytest.raises(RigParameterError, match="cylinder 3 needs") as err:
        load_rig(rig_file(stroke_mm="40.0", home_cylinder_position_mm="[20.0, 20.0, 20.0]"))
    assert err.value.source.endswith("rig.toml: cylinders.stroke_mm")
    assert "40 mm stroke" in err.value.message


def test_off_centre_home_names_the_home_position(rig_file):
    with pytest.raises(RigParameterError, match="cylinder 3") as err:
        load_rig(rig_file(home_cylinder_position_mm="[25.0, 25.0, 12.0]"))
    assert err.value.source.endswith(": geometry.home_cylinder_position_mm")


def test_long_lever_needs_more_stroke(rig_file):
    # a 400 mm lever arm turns the same angles into about 2.7 times the travel
    with pytest.raises(RigParameterError, match="cylinder 1 needs") as err:
        load_rig(rig_file(lever_arm_mm="[400.0, 120.0]", base_distance_mm="[450.0, 150.0]"))
    assert err.value.source.endswith(": cylinders.stroke_mm")


def test_crank_near_dead_point_names_the_crank_angle(rig_file):
    with pytest.raises(RigParameterError, match="dead points") as err:
        load_rig(rig_file(crank_angle_home_rad="[1.5707963267948966, 3.1]"))
    assert err.value.source.endswith(": geometry.crank_angle_home_rad")
    assert "cylinder 2" in err.value.message


def test_stroke_through_a_dead_point_names_the_stroke(rig_file):
    # small crank: the workspace fits, but the full stroke pulls the crank out of reach
    with pytest.raises(RigParameterError, match="dead point") as err:
        load_rig(rig_file(lever_arm_mm="[40.0, 120.0]", base_distance_mm="[45.0, 150.0]"))
    assert err.value.source.endswith(": cylinders.stroke_mm")
    assert "cylinder 1" in err.value.message


def test_workspace_behind_the_pivot_names_the_rod_length(rig_file):
    with pytest.raises(RigParameterError, match="pivot") as err:
        load_rig(rig_file(rod_length_home_mm="15.0"))
    assert err.value.source.endswith(": geometry.rod_length_home_mm")
