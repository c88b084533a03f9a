"""The flag rules: smoothstep, steps, windows, Leibniz and chain rules against finite
differences and closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from tumourmimic.flags import (
    ORDERS,
    chain,
    leibniz,
    smoothstep,
    smoothstep_integral,
    step,
    window,
)


def _fd_check(t: np.ndarray, flag: np.ndarray, rtol: float = 1e-3) -> None:
    # each entry is the time derivative of the one before (central differences)
    dt = t[1] - t[0]
    for m in range(flag.shape[0] - 1):
        fd = np.gradient(flag[m], dt, axis=0)
        scale = max(1.0, np.abs(flag[m + 1]).max())
        assert np.max(np.abs(fd[2:-2] - flag[m + 1][2:-2])) < rtol * scale, m


def test_smoothstep_is_c3_and_clamped():
    x = np.linspace(-0.1, 1.1, 12001)
    s = smoothstep(x)
    assert s.shape == (ORDERS, x.size)
    assert s[0, 0] == 0.0 and s[0, -1] == 1.0
    _fd_check(x, s)
    ends = smoothstep(np.array([0.0, 1.0]))
    assert (ends[1:] == 0.0).all()
    assert ends[0].tolist() == [0.0, 1.0]


def test_smoothstep_integral_is_exact():
    x = np.linspace(0.0, 1.0, 20001)
    trap = np.concatenate([[0.0], np.cumsum(0.5 * (smoothstep(x)[0][1:] + smoothstep(x)[0][:-1])
                                             * np.diff(x))])
    np.testing.assert_allclose(smoothstep_integral(x), trap, atol=1e-9)
    assert smoothstep_integral(1.0) == pytest.approx(0.5, abs=1e-15)


def test_step_scales_the_derivatives_with_its_length():
    t = np.linspace(-1.0, 4.0, 50001)
    w = step(t, 2.5, t0_s=0.5)
    _fd_check(t, w)
    assert w[0, t < 0.5].max() == 0.0 and w[0, t > 3.0].min() == 1.0
    # S'(1/2) = 140 x^3 (1 - x)^3 = 35/16: the peak rate of a step is 35/16 of the mean
    assert w[1].max() == pytest.approx(35.0 / 16.0 / 2.5, rel=1e-6)
    unit = step(t, 0.0, t0_s=1.0)
    assert (unit[0] == (t >= 1.0)).all() and not unit[1:].any()


def test_window_ramps_in_and_out():
    t = np.linspace(-0.5, 10.5, 110001)
    w = window(t, 10.0, 2.0, 3.0)
    _fd_check(t, w)
    assert (w[:, (t >= 2.0) & (t <= 7.0)] == [[1.0], [0.0], [0.0], [0.0]]).all()
    assert not w[:, (t < 0.0) | (t > 10.0)].any()


def test_leibniz_and_chain_against_closed_forms():
    t = np.linspace(0.0, 2.0, 2001)
    a = np.stack([np.sin(t), np.cos(t), -np.sin(t), -np.cos(t)])
    b = np.stack([np.exp(2 * t), 2 * np.exp(2 * t), 4 * np.exp(2 * t), 8 * np.exp(2 * t)])
    ab = leibniz(a, b)
    # (sin t e^{2t})''' = e^{2t} (2 sin t + 11 cos t)
    np.testing.assert_allclose(ab[3], np.exp(2 * t) * (2 * np.sin(t) + 11 * np.cos(t)),
                               rtol=1e-12)
    _fd_check(t, ab)
    np.testing.assert_allclose(leibniz(b, a), ab, rtol=1e-12, atol=1e-12)
    # sin(t^2): g = sin at theta = t^2
    theta = np.stack([t**2, 2 * t, 2 * np.ones_like(t), np.zeros_like(t)])
    g = np.stack([np.sin(t**2), np.cos(t**2), -np.sin(t**2), -np.cos(t**2)])
    f = chain(g, theta)
    np.testing.assert_allclose(f[3], -8 * t**3 * np.cos(t**2) - 12 * t * np.sin(t**2),
                               atol=1e-12)
    _fd_check(t, f)
