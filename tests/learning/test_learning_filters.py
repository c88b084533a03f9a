"""Q filter (zero phase, exactly periodic) and the smoothness of correction flags."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate, signal

from tumourmimic.errors import ControllerParameterError
from tumourmimic.learning import (
    AxisLearner,
    ILCSettings,
    QFilter,
    blend_flags,
    fade_flag,
    periodic_flag,
    spline_flag,
)

DT = 1e-3


def test_periodic_q_equals_forward_backward_on_the_periodic_extension() -> None:
    rng = np.random.default_rng(1)
    n = 1000
    x = rng.standard_normal(n)
    q = QFilter(DT, 5.0, 4, periodic=True)
    # Forward-backward filtering of many repeated periods, read off in the middle, is
    # the steady state the circular filter must reproduce exactly.
    long = np.tile(x, 21)
    ref = signal.sosfiltfilt(q.sos, long)[10 * n:11 * n]
    assert np.max(np.abs(q(x) - ref)) < 1e-9 * np.max(np.abs(ref)) + 1e-12


def test_periodic_q_is_zero_phase_and_exactly_periodic() -> None:
    n = 2000
    t = np.arange(n) * DT
    q = QFilter(DT, 5.0, 4, periodic=True)
    f0 = 1.0 / (n * DT)
    for k in (1, 5, 9):  # 0.5, 2.5 and 4.5 Hz
        x = np.sin(2 * np.pi * k * f0 * t + 0.3)
        y = q(x)
        gain = q.gain([k * f0])[0]
        # zero phase: the output is the input times a real gain, no shift at all
        assert np.max(np.abs(y - gain * x)) < 1e-12
    # exact periodicity: filtering a rotated period gives the rotated result
    rng = np.random.default_rng(2)
    x = rng.standard_normal(n)
    assert np.max(np.abs(q(np.roll(x, 317)) - np.roll(q(x), 317))) < 1e-12
    # and the trigonometric interpolant joins at the boundary in value and derivatives
    flag = periodic_flag(q(x), DT)
    for m in range(4):
        ext = np.concatenate([flag[m], flag[m, :5]])
        jump = np.abs(np.diff(ext))
        assert jump[n - 1] <= 1.01 * np.max(jump[: n - 1])


def test_q_gain_is_squared_butterworth() -> None:
    q = QFilter(DT, 5.0, 4)
    g = q.gain([0.0, 5.0, 10.0])
    assert g[0] == pytest.approx(1.0, abs=1e-12)
    assert g[1] == pytest.approx(0.5, rel=1e-6)  # -3 dB per pass, -6 dB zero-phase
    assert g[2] < 1.0 / 200.0


def test_nonperiodic_q_has_no_lag_and_keeps_a_ramp() -> None:
    n = 3000
    t = np.arange(n) * DT
    q = QFilter(DT, 5.0, 4, periodic=False, padtype="odd")
    x = np.sin(2 * np.pi * 0.7 * t)
    y = q(x)
    inner = slice(500, -500)
    lag = signal.correlate(y[inner], x[inner], mode="full")
    assert np.argmax(lag) - (y[inner].size - 1) == 0
    assert np.max(np.abs(y[inner] - x[inner])) < 1e-4
    ramp = 1e-3 + 2e-3 * t
    # odd reflection keeps value and slope: no edge droop of a ramp
    assert np.max(np.abs(q(ramp) - ramp)) < 1e-5 * np.max(ramp)


def test_q_rejects_bad_cutoff() -> None:
    with pytest.raises(ControllerParameterError, match="cutoff"):
        QFilter(DT, 600.0)
    with pytest.raises(ControllerParameterError, match="order"):
        QFilter(DT, 5.0, order=0)


def test_periodic_derivatives_are_exact_for_trigonometric_signals() -> None:
    n = 2000
    t = np.arange(n) * DT
    w = 2 * np.pi * 3 / (n * DT)
    x = 1e-3 * np.sin(w * t) + 2e-4 * np.cos(4 * w * t)
    flag = periodic_flag(x, DT)
    expected = [
        x,
        1e-3 * w * np.cos(w * t) - 2e-4 * 4 * w * np.sin(4 * w * t),
        -1e-3 * w**2 * np.sin(w * t) - 2e-4 * (4 * w) ** 2 * np.cos(4 * w * t),
        -1e-3 * w**3 * np.cos(w * t) + 2e-4 * (4 * w) ** 3 * np.sin(4 * w * t),
    ]
    for m in range(4):
        assert np.max(np.abs(flag[m] - expected[m])) < 1e-7 * np.max(np.abs(expected[m]))


def test_spline_derivatives_are_accurate_for_what_q_passes() -> None:
    n = 4000
    t = np.arange(n) * DT
    cutoff = 5.0
    w = 2 * np.pi * 2.0
    x = 1e-3 * np.sin(w * t + 0.2) + 5e-4 * np.exp(-(((t - 2.0) / 0.2) ** 2))
    flag = spline_flag(x, DT, 1.0 / (10 * cutoff))
    # Analytic derivatives of the Gaussian bump by repeated differentiation of polynomials.
    s = (t - 2.0) / 0.2
    g = np.exp(-(s**2))
    bump = [g, -2 * s * g / 0.2, (4 * s**2 - 2) * g / 0.2**2, (-8 * s**3 + 12 * s) * g / 0.2**3]
    sine = [np.sin(w * t + 0.2), w * np.cos(w * t + 0.2), -(w**2) * np.sin(w * t + 0.2),
            -(w**3) * np.cos(w * t + 0.2)]
    inner = slice(200, -200)
    for m in range(4):
        exact = 1e-3 * sine[m] + 5e-4 * bump[m]
        err = np.max(np.abs(flag[m, inner] - exact[inner])) / np.max(np.abs(exact))
        assert err < 2e-3, (m, err)


def _smoothness(flag: np.ndarray, dt: float) -> list[float]:
    """How far each derivative is from being the derivative of the one below it.

    ``flag[m] - flag[m][0]`` against the trapezoidal integral of ``flag[m + 1]``, relative
    to the range of ``flag[m]``; plus the largest sample-to-sample jump of the jerk
    relative to its peak, divided by ``2 pi 20 Hz dt`` (the largest relative step of a
    sinusoid of 20 Hz): below 1 the jerk behaves like a signal band-limited to 20 Hz; a
    step or kink of the jerk would show up as one large jump.
    """
    out = []
    for m in range(3):
        integral = integrate.cumulative_trapezoid(flag[m + 1], dx=dt, initial=0.0)
        dev = flag[m] - flag[m][0] - integral
        out.append(float(np.max(np.abs(dev)) / np.ptp(flag[m])))
    jump = np.max(np.abs(np.diff(flag[3]))) / np.max(np.abs(flag[3]))
    out.append(float(jump / (2 * np.pi * 20.0 * dt)))
    return out


@pytest.mark.parametrize("periodic", [True, False])
def test_correction_flag_from_a_noisy_update_is_smooth(periodic: bool) -> None:
    """One learning step on a rough error (noise, friction jumps) gives a smooth flag."""
    n = 3000
    t = np.arange(n) * DT
    rng = np.random.default_rng(3)
    error = (2e-6 * rng.standard_normal(n) + 1e-4 * np.sign(np.sin(2 * np.pi * t / 1.5))
             + 5e-5 * np.sin(2 * np.pi * 1.3 * t))
    st_ = ILCSettings(periodic=periodic, q_cutoff_hz=5.0, kappa=20, fade_in_s=0.25)
    ax = AxisLearner(n, DT, st_)
    flag = ax.shape(0.5 * error)
    # each derivative is the derivative of the one below, the jerk has no steps
    integral_errors = _smoothness(flag, DT)
    assert max(integral_errors[:3]) < 1e-3
    assert integral_errors[3] < 1.0
    # the jerk stays within what a signal band-limited to a few cutoffs can have
    band = 2 * np.pi * 5.0
    assert np.max(np.abs(flag[3])) < 30 * band**3 * np.max(np.abs(flag[0]))
    # no energy of the third derivative left far above the cutoff
    spec = np.abs(np.fft.rfft(flag[3] * np.hanning(n))) ** 2
    f = np.fft.rfftfreq(n, DT)
    assert spec[f > 40.0].sum() < 1e-4 * spec.sum()


def test_fade_makes_the_flag_start_at_zero() -> None:
    n = 2000
    t = np.arange(n) * DT
    flag = periodic_flag(1e-3 * np.cos(2 * np.pi * t / (n * DT)), DT)
    faded = fade_flag(flag, DT, 0.25, 0.25)
    assert np.all(np.abs(faded[:, 0]) < 1e-18)
    assert np.all(np.abs(faded[:, -1]) < 1e-18)
    mid = slice(300, -300)
    assert np.allclose(faded[:, mid], flag[:, mid])
    errors = _smoothness(faded, DT)
    assert max(errors[:3]) < 1e-3
    assert errors[3] < 1.0


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), blend=st.floats(0.2, 2.0))
def test_blend_joins_two_periodic_corrections_without_a_step(seed: int, blend: float) -> None:
    n = 2000  # one period of 2 s
    rng = np.random.default_rng(seed)
    q = QFilter(DT, 5.0, 4)
    old = periodic_flag(q(1e-3 * rng.standard_normal(n)), DT)
    new = periodic_flag(q(1e-3 * rng.standard_normal(n)), DT)
    applied = blend_flags(old, new, DT, blend)
    # Start of the period: equals the old correction (which joins the previous period).
    assert np.allclose(applied[:, 0], old[:, 0], rtol=0.0, atol=1e-15)
    # Across the next boundary the applied flag continues into the new correction's
    # start (periodic): the step there is no larger than a step between two samples.
    ext = np.concatenate([applied, new[:, :1]], axis=1)
    for m in range(4):
        jumps = np.abs(np.diff(ext[m]))
        assert jumps[-1] <= 1.05 * np.max(jumps[:-1])
    if blend < 2.0 - DT:
        assert np.allclose(applied[:, -1], new[:, -1], rtol=0.0, atol=1e-15)
    errors = _smoothness(applied, DT)
    assert max(errors[:3]) < 1e-3
    assert errors[3] < 1.0
