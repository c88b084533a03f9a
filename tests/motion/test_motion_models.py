"""Breathing models and waveforms: closed form, derivatives, conventions, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from motion_helpers import fd_mismatch

from tumourmimic.errors import MotionParameterError
from tumourmimic.flags import smoothstep, smoothstep_integral
from tumourmimic.motion import MODEL_NAMES, SeppenwooldeModel, Waveform, make_model
from tumourmimic.motion._calculus import cos_power_flag
from tumourmimic.motion.models import WAVEFORM_SHAPES, unit_waveform

# Instants that avoid nothing in particular: cycle starts, quarter cycles and odd points.
T_CHECK = np.concatenate([np.linspace(0.0137, 23.9, 1500), [1.0, 2.0, 4.0, 6.0, 8.0]])


def test_seppenwoolde_matches_closed_form_at_chosen_instants():
    # r = r0 - b cos^4(pi t / 4 - phi), r0 = b/2 (centred), b = (2, 4, 12), phi_AP = -0.3.
    m = SeppenwooldeModel()
    t = np.array([0.0, 1.0, 2.0, 0.5, 3.0])
    r = m.flag_at(t)[0]
    b = np.array([2.0, 4.0, 12.0])
    phi = np.array([0.0, -0.3, 0.0])
    expected = b / 2 - b * np.cos(np.pi * t[:, None] / 4.0 - phi) ** 4
    np.testing.assert_allclose(r, expected, atol=1e-12)
    # Hand values for CC: t = 0 inhale extreme -6 mm, t = 2 s exhale rest +6 mm,
    # t = 1 s: cos^4(pi/4) = 1/4, so 6 - 12/4 = 3 mm.
    assert r[0, 2] == pytest.approx(-6.0)
    assert r[1, 2] == pytest.approx(3.0)
    assert r[2, 2] == pytest.approx(6.0)


def test_seppenwoolde_velocity_closed_form():
    # d/dt [-b cos^4(w t)] = 4 b w cos^3(w t) sin(w t), w = pi / tau.
    m = SeppenwooldeModel(phase_rad=(0, 0, 0))
    t = np.array([0.3, 1.1, 2.7])
    w = math.pi / 4.0
    expected = 4 * 12.0 * w * np.cos(w * t) ** 3 * np.sin(w * t)
    np.testing.assert_allclose(m.flag_at(t)[1, :, 2], expected, rtol=1e-12)


def test_offset_is_the_middle_and_phase_lead_means_earlier():
    m = SeppenwooldeModel(offset_mm=(1.0, -2.0, 5.0))
    s = m.sample(1000.0, 4.0)
    mid = 0.5 * (s.position_mm.max(axis=0) + s.position_mm.min(axis=0))
    np.testing.assert_allclose(mid, [1.0, -2.0, 5.0], atol=1e-6)
    np.testing.assert_allclose(s.peak_to_peak_mm(), [2.0, 4.0, 12.0], atol=1e-5)
    # AP (phase -0.3) reaches its inhale extreme 0.3 tau / pi = 0.382 s before CC: in
    # [2, 5] s, CC at 4 s, AP at 3.618 s.
    s = m.sample(1000.0, 3.0, start_s=2.0)
    t_cc = s.t_s[np.argmin(s.position_mm[:, 2])]
    t_ap = s.t_s[np.argmin(s.position_mm[:, 1])]
    assert t_cc == pytest.approx(4.0, abs=1.5e-3)
    assert t_cc - t_ap == pytest.approx(0.3 * 4.0 / math.pi, abs=1.5e-3)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_derivatives_match_finite_differences(name):
    err = fd_mismatch(make_model(name), T_CHECK)
    assert max(err) < 1e-4, err


def test_irregular_model_derivatives_match_finite_differences():
    m = make_model("seppenwoolde", seed=7)
    t = np.linspace(0.011, 130.0, 4000)
    assert max(fd_mismatch(m, t)) < 1e-4


@settings(max_examples=25, deadline=None)
@given(
    n=st.one_of(st.just(1.0), st.floats(1.5, 6.0)),
    tau=st.floats(1.0, 10.0),
    phase=st.floats(-3.0, 3.0),
)
def test_derivatives_for_any_shape_and_period(n, tau, phase):
    m = SeppenwooldeModel(tau_s=tau, shape_n=n, phase_rad=(phase, 0.0, -phase))
    t = np.linspace(0.0123, 3 * tau, 700)
    assert max(fd_mismatch(m, t, h=1e-6 * tau)) < 1e-3


@settings(max_examples=40, deadline=None)
@given(m=st.one_of(st.just(2.0), st.floats(3.0, 40.0)), x=st.floats(-10.0, 10.0))
def test_cos_power_derivatives(m, x):
    h = 1e-6
    g = cos_power_flag(np.array([x - h, x, x + h]), m)
    for j in range(3):
        fd = (g[j, 2] - g[j, 0]) / (2 * h)
        assert fd == pytest.approx(g[j + 1, 1], abs=1e-5 * (1 + m**3))


def test_smoothstep_is_c3_and_integrates_exactly():
    s = smoothstep(np.array([0.0, 1.0]))
    np.testing.assert_allclose(s[:, 0], [0, 0, 0, 0], atol=1e-14)
    np.testing.assert_allclose(s[:, 1], [1, 0, 0, 0], atol=1e-14)
    x = np.linspace(0, 1, 20001)
    trap = np.trapezoid(smoothstep(x)[0], x)
    assert smoothstep_integral(np.array(1.0)) == pytest.approx(0.5, abs=1e-15)
    assert trap == pytest.approx(0.5, abs=1e-9)


@pytest.mark.parametrize("shape", WAVEFORM_SHAPES)
def test_unit_waveforms_span_exactly_one_and_are_periodic(shape):
    u = np.linspace(0.0, 1.0, 200001)
    w = unit_waveform(shape, u)
    assert w[0].max() - w[0].min() == pytest.approx(1.0, abs=1e-8)
    assert w[0].max() == pytest.approx(0.5, abs=1e-8)
    # C3 across the period boundary: value and three derivatives agree at u = 0 and 1.
    ends = unit_waveform(shape, np.array([-1e-12, 1e-12]))
    np.testing.assert_allclose(ends[:, 0], ends[:, 1], atol=1e-6 * np.abs(w).max())


@pytest.mark.parametrize("shape", ["sawtooth", "sharkfin"])
def test_smoothed_shapes_have_bounded_continuous_jerk(shape):
    u = np.linspace(0.0, 2.0, 400001)
    w = unit_waveform(shape, u)
    jumps = np.abs(np.diff(w[3]))
    # Continuous jerk: neighbouring samples 5e-6 cycle apart never jump by more than a
    # tiny fraction of the jerk's range (a kink would jump by O(1) of it).
    assert jumps.max() < 1e-2 * np.ptp(w[3])
    assert np.all(np.isfinite(w))


def test_cos4_and_cos6_waveforms_equal_the_model():
    t = np.linspace(0, 8, 333)
    for shape, n in (("cos4", 2.0), ("cos6", 3.0)):
        wf = Waveform(shape, phase_rad=(0.1, -0.3, 0.2))
        m = SeppenwooldeModel(shape_n=n, phase_rad=(0.1, -0.3, 0.2))
        np.testing.assert_allclose(wf.flag_at(t), m.flag_at(t), atol=1e-10)


def test_sine_waveform_closed_form():
    wf = Waveform("sin", tau_s=5.0, amplitude_mm=(1, 2, 10), phase_rad=(0, 0, 0.5))
    t = np.array([0.0, 1.25, 2.0])
    expected = 5.0 * np.sin(2 * np.pi * t / 5.0 - 2 * 0.5)
    np.testing.assert_allclose(wf.flag_at(t)[0, :, 2], expected, atol=1e-12)


def test_hysteresis3d_opens_a_loop():
    s = make_model("hysteresis3d").sample(200.0, 4.0, endpoint=False)
    ap, cc = s.position_mm[:, 1], s.position_mm[:, 2]
    # Shoelace area of the AP-CC loop: zero for in-phase motion.
    area = 0.5 * abs(np.dot(ap, np.roll(cc, -1)) - np.dot(cc, np.roll(ap, -1)))
    assert area > 0.2 * (np.pi / 4 * np.ptp(ap) * np.ptp(cc))


def test_periodic_models_repeat_and_irregular_ones_do_not():
    for name in MODEL_NAMES:
        m = make_model(name)
        assert m.period_s == 4.0
        t = np.linspace(0, 4, 50)
        np.testing.assert_allclose(m.flag_at(t), m.flag_at(t + 4.0), atol=1e-9)
    assert make_model("seppenwoolde", seed=1).period_s is None


def test_seed_reproduces_and_horizon_does_not_change_values():
    a = make_model("seppenwoolde", seed=3)
    b = make_model("seppenwoolde", seed=3)
    c = make_model("seppenwoolde", seed=4)
    t = np.linspace(0, 30, 400)
    np.testing.assert_array_equal(a.flag_at(t), b.flag_at(t))
    assert not np.allclose(a.flag_at(t)[0], c.flag_at(t)[0])
    long_t = np.concatenate([t, [3000.0]])
    np.testing.assert_array_equal(a.flag_at(long_t)[:, :-1], a.flag_at(t))


def test_variation_changes_amplitude_and_period_per_cycle():
    m = SeppenwooldeModel(amplitude_variation=0.15, period_variation=0.1, seed=2)
    s = m.sample(50.0, 400.0)
    cc = s.position_mm[:, 2]
    # Exhale rest stays at +6 mm; inhale depth varies cycle to cycle.
    assert cc.max() == pytest.approx(6.0, abs=1e-6)
    minima = cc[1:-1][(cc[1:-1] < cc[:-2]) & (cc[1:-1] <= cc[2:])]
    assert minima.std() > 0.5
    # Cycle count: each cycle has one inhale minimum; ~100 at tau = 4 s.
    assert 85 < minima.size < 115


def test_drift_and_cardiac_are_added():
    base = SeppenwooldeModel()
    drift = SeppenwooldeModel(drift_mm_per_min=(0, 0, 2.0), seed=5)
    heart = SeppenwooldeModel(cardiac_mm=(0, 0, 1.0), cardiac_hz=1.2)
    t = np.linspace(0, 600, 3001)
    d = drift.flag_at(t)[0, :, 2] - base.flag_at(t)[0, :, 2]
    assert d[0] == 0.0 and np.ptp(d) > 0.5
    h = heart.flag_at(t)[0, :, 2] - base.flag_at(t)[0, :, 2]
    np.testing.assert_allclose(h, 0.5 * np.sin(2 * np.pi * 1.2 * t), atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "source"),
    [
        ({"tau_s": 0.1}, "tau_s"),
        ({"tau_s": float("nan")}, "tau_s"),
        ({"shape_n": 1.2}, "shape_n"),
        ({"shape_n": 0.5}, "shape_n"),
        ({"amplitude_mm": (1, 2)}, "amplitude_mm"),
        ({"amplitude_mm": (1, -2, 3)}, "amplitude_mm"),
        ({"phase_rad": (0, float("inf"), 0)}, "phase_rad"),
        ({"amplitude_variation": 0.6}, "amplitude_variation"),
        ({"cardiac_hz": 5.0}, "cardiac_hz"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
    ],
)
def test_bad_model_parameters_name_the_parameter(kwargs, source):
    with pytest.raises(MotionParameterError) as info:
        SeppenwooldeModel(**kwargs)
    assert info.value.source == source


def test_make_model_rejects_what_does_not_apply():
    with pytest.raises(MotionParameterError, match="unknown model"):
        make_model("triangle")
    with pytest.raises(MotionParameterError) as info:
        make_model("sin", seed=1)
    assert info.value.source == "seed"
    with pytest.raises(MotionParameterError) as info:
        make_model("cos4", shape_n=3)
    assert info.value.source == "shape_n"
