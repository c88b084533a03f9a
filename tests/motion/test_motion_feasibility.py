"""Feasibility: every violation, grouped into intervals with time, axis and worst value."""

from __future__ import annotations

import numpy as np
import pytest

from tumourmimic.errors import InfeasibleMotionError, MotionParameterError
from tumourmimic.motion import (
    FeasibilityLimits,
    MotionSamples,
    SeppenwooldeModel,
    check_feasibility,
    make_model,
)


def _samples(pos=None, vel=None, acc=None, n=11):
    t = np.arange(n) * 0.1
    flag = np.zeros((4, n, 3))
    for j, part in enumerate((pos, vel, acc)):
        if part is not None:
            flag[j] = part
    return MotionSamples(t, flag, 10.0, "synthetic")


def test_default_model_is_feasible_with_documented_defaults():
    limits = FeasibilityLimits()
    assert limits.workspace_min_mm == (-10.0, -10.0, -20.0)
    assert limits.workspace_max_mm == (10.0, 10.0, 20.0)
    assert limits.velocity_mm_s == (60.0,) * 3
    assert limits.acceleration_mm_s2 == (600.0,) * 3
    report = check_feasibility(SeppenwooldeModel().sample(500.0, 20.0))
    assert report.feasible and report.problems == []
    report.raise_if_infeasible()


def test_every_interval_is_reported_with_axis_time_and_worst_value():
    pos = np.zeros((11, 3))
    pos[2:4, 2] = [21.0, 22.5]  # CC above +20 at t = 0.2-0.3 s
    pos[7, 2] = 20.5  # and again at t = 0.7 s
    pos[5:9, 0] = -11.0  # LR below -10 from 0.5 to 0.8 s
    vel = np.zeros((11, 3))
    vel[9, 1] = -70.0  # AP too fast at 0.9 s
    acc = np.zeros((11, 3))
    acc[0:2, 1] = [700.0, 650.0]
    report = check_feasibility(_samples(pos, vel, acc))
    assert not report.feasible
    got = [(v.axis, v.kind, v.t_start_s, v.t_end_s, v.worst, v.limit) for v in report.violations]
    assert got == [
        ("AP", "acceleration", 0.0, pytest.approx(0.1), 700.0, 600.0),
        ("CC", "workspace", pytest.approx(0.2), pytest.approx(0.3), 22.5, 20.0),
        ("LR", "workspace", pytest.approx(0.5), pytest.approx(0.8), -11.0, -10.0),
        ("CC", "workspace", pytest.approx(0.7), pytest.approx(0.7), 20.5, 20.0),
        ("AP", "velocity", pytest.approx(0.9), pytest.approx(0.9), -70.0, -60.0),
    ]
    text = report.problems
    assert len(text) == 5
    assert "CC position reaches 22.5 mm, above the workspace maximum 20 mm" in text[1]
    assert "from t = 0.200 s to 0.300 s" in text[1]
    assert "AP velocity reaches -70 mm/s, beyond the limit of 60 mm/s, at t = 0.900 s" in text[4]
    assert report.violations[0].as_dict()["unit"] == "mm/s^2"
    with pytest.raises(InfeasibleMotionError, match="5 limit violation"):
        report.raise_if_infeasible()


def test_large_motion_breaks_workspace_every_cycle():
    m = make_model("cos4", amplitude_mm=(2, 4, 44))  # CC +-22 mm
    report = check_feasibility(m.sample(200.0, 12.0))
    cc = [v for v in report.violations if v.axis == "CC" and v.kind == "workspace"]
    # Inhale extremes (below) at 0, 4, 8, 12 s; exhale (above) at 2, 6, 10 s.
    assert len(cc) == 7
    below = [round(v.t_start_s + v.t_end_s) / 2 for v in cc if v.worst < 0]
    assert below == [0.0, 4.0, 8.0, 12.0]
    assert {round(v.worst) for v in cc} == {22, -22}


def test_custom_limits_and_their_validation():
    s = SeppenwooldeModel().sample(100.0, 8.0)
    tight = FeasibilityLimits(velocity_mm_s=(100, 100, 5.0))
    report = check_feasibility(s, tight)
    assert {v.axis for v in report.violations} == {"CC"}
    assert {v.kind for v in report.violations} == {"velocity"}
    with pytest.raises(MotionParameterError):
        FeasibilityLimits(velocity_mm_s=(1, 0, 1))
    with pytest.raises(MotionParameterError):
        FeasibilityLimits(workspace_min_mm=(10, -10, -20))
