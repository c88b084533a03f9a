"""MotionSamples, sampling grids, segments and ramps."""

from __future__ import annotations

import numpy as np
import pytest
from motion_helpers import fd_mismatch

from tumourmimic.errors import MotionParameterError
from tumourmimic.flags import window
from tumourmimic.motion import (
    AXES,
    MotionSamples,
    Ramped,
    Segment,
    SeppenwooldeModel,
    make_model,
    prepare_run,
)


def test_axes_order_and_sample_layout():
    assert AXES == ("LR", "AP", "CC")
    s = SeppenwooldeModel().sample(100.0, 2.0)
    assert s.t_s.shape == (201,)
    assert s.flag_mm.shape == (4, 201, 3)
    assert s.rate_hz == 100.0
    assert s.duration_s == pytest.approx(2.0)
    assert s.t is s.t_s
    np.testing.assert_array_equal(s.velocity_mm_s, s.flag_mm[1])
    np.testing.assert_allclose(s.flag_m, s.flag_mm * 1e-3)
    assert "seppenwoolde" in s.source


def test_samples_are_read_only_copies():
    t = np.linspace(0, 1, 5)
    flag = np.zeros((4, 5, 3))
    s = MotionSamples(t, flag, 4.0, "test")
    flag[0, 0, 0] = 1.0
    assert s.flag_mm[0, 0, 0] == 0.0
    with pytest.raises(ValueError):
        s.flag_mm[0, 0, 0] = 2.0
    with pytest.raises(ValueError):
        MotionSamples(t, np.zeros((3, 5, 3)), 4.0, "bad shape")


def test_grid_with_and_without_endpoint():
    m = SeppenwooldeModel()
    assert m.sample(500.0, 4.0).n_samples == 2001
    one_period = m.sample(500.0, 4.0, endpoint=False)
    assert one_period.n_samples == 2000
    # Circular: the sample after the last is the first of the next period.
    np.testing.assert_allclose(m.flag_at([4.0])[:, 0], one_period.flag_mm[:, 0], atol=1e-12)
    with pytest.raises(MotionParameterError) as info:
        m.sample(500.0)
    assert info.value.source == "duration_s"
    with pytest.raises(MotionParameterError) as info:
        m.sample(0.0, 1.0)
    assert info.value.source == "rate_hz"
    with pytest.raises(MotionParameterError, match="at most"):
        m.sample(1e6, 1e3)


def test_segment_retimes_and_checks_bounds():
    m = SeppenwooldeModel()
    seg = Segment(m, 3.0, 10.0)
    t = np.linspace(0, 10, 7)
    np.testing.assert_allclose(seg.flag_at(t), m.flag_at(t + 3.0))
    assert seg.duration_s == 10.0
    assert seg.period_s == 4.0
    with pytest.raises(MotionParameterError):
        Segment(m, -1.0, 5.0)
    inner = Segment(m, 0.0, 20.0)
    with pytest.raises(MotionParameterError, match="past the end"):
        Segment(inner, 15.0, 10.0)
    with pytest.raises(MotionParameterError, match="at or after the end"):
        Segment(inner, 20.0, 1.0)


def test_ramp_window_is_c3_with_exact_derivatives():
    t = np.linspace(-1.0, 11.0, 5001)
    w = window(t, 10.0, 2.0, 3.0)
    assert np.all(w[0][(t >= 2) & (t <= 7)] == 1.0)
    assert np.all(w[:, (t < 0) | (t > 10)] == 0.0)
    h = 1e-6
    for j in range(3):
        fd = (window(t + h, 10, 2, 3)[j] - window(t - h, 10, 2, 3)[j]) / (2 * h)
        assert np.max(np.abs(fd - w[j + 1])) < 1e-4 * np.max(np.abs(w[j + 1]))


@pytest.mark.parametrize("name", ["seppenwoolde", "sawtooth", "sharkfin"])
def test_ramped_motion_derivatives_match_finite_differences(name):
    run = Ramped(Segment(make_model(name), 0.7, 20.0), 3.0)
    t = np.linspace(0.001, 19.999, 3000)
    assert max(fd_mismatch(run, t)) < 1e-4


def test_ramped_run_starts_and_ends_at_rest():
    model = SeppenwooldeModel()
    run = prepare_run(model, start_s=1.0, duration_s=30.0, ramp_s=4.0)
    ends = run.flag_at([0.0, 30.0])
    start_point = model.flag_at([1.0])[0, 0]
    np.testing.assert_allclose(ends[0, 0], start_point, atol=1e-12)
    np.testing.assert_allclose(ends[0, 1], start_point, atol=1e-12)
    np.testing.assert_allclose(ends[1:], 0.0, atol=1e-12)
    # In the middle the run is the model itself.
    t = np.linspace(4.0, 26.0, 50)
    np.testing.assert_allclose(run.flag_at(t), model.flag_at(t + 1.0), atol=1e-12)
    assert run.period_s is None and run.duration_s == 30.0


def test_ramp_to_a_given_rest_point():
    run = Ramped(Segment(SeppenwooldeModel(), 0.0, 10.0), 2.0, 1.0, rest_mm=(0, 0, 6.0))
    np.testing.assert_allclose(run.flag_at([0.0, 10.0])[0], [[0, 0, 6.0], [0, 0, 6.0]])


def test_ramp_errors():
    seg = Segment(SeppenwooldeModel(), 0.0, 10.0)
    with pytest.raises(MotionParameterError, match="do not fit"):
        Ramped(seg, 6.0)
    with pytest.raises(MotionParameterError) as info:
        Ramped(seg, -1.0)
    assert info.value.source == "ramp_in_s"
    with pytest.raises(MotionParameterError) as info:
        Ramped(SeppenwooldeModel(), 1.0)
    assert info.value.source == "duration_s"
