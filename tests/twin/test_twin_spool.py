"""The valve spool of the twin against closed forms: second-order small-signal response
(steps and sines: bandwidth, damping), slew limit on large steps, the first-order option."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from tumourmimic.rig import RigParams
from tumourmimic.twin import SPOOL_A, SPOOL_VA, equilibrium_state, simulate_valve_sequence

DT = 2e-5   # recording interval, s (the spool's own time scale is ~ 1.6 ms)


def _spool_response(rig: RigParams, u: np.ndarray, s0: float = 0.0) -> tuple[np.ndarray, ...]:
    """Spool position and velocity of valve 1A for the input sequence ``u`` (held per DT)."""
    seq = np.zeros((u.size, 6))
    seq[:, 0] = u
    state0 = equilibrium_state(rig)
    state0[0, SPOOL_A] = s0
    res = simulate_valve_sequence(rig, seq, DT, step_s=DT, state0=state0, sensor_noise=False)
    return res.t_s, res.states[:, 0, SPOOL_A], res.states[:, 0, SPOOL_VA]


def _second_order(rig: RigParams) -> signal.TransferFunction:
    v = rig.valves[0]
    w = 2 * math.pi * v.spool_bandwidth_hz
    return signal.TransferFunction([w * w], [1.0, 2 * v.spool_damping * w, w * w])


def test_shipped_spool_is_second_order_100hz(rig):
    v = rig.valves[0]
    assert v.spool_model == "second-order"
    assert v.spool_bandwidth_hz == pytest.approx(100.0)
    assert v.spool_damping == pytest.approx(0.7)
    assert v.spool_full_stroke_s >= 3e-3


def test_small_step_follows_the_linear_second_order_response(rig):
    # 0 -> 0.2: the position loop's velocity demand k * 0.2 = 90 1/s stays far below the
    # slew limit (667 1/s), so the spool is the linear system w_n^2 / (s^2 + 2 zeta w_n s + w_n^2).
    n = 1000
    t, s, _ = _spool_response(rig, np.full(n, 0.2))
    _, y = signal.step(_second_order(rig), T=t)
    assert np.abs(s - 0.2 * y).max() < 2e-5
    overshoot = s.max() / 0.2 - 1.0
    assert overshoot == pytest.approx(math.exp(-math.pi * 0.7 / math.sqrt(1 - 0.49)), abs=2e-3)


@pytest.mark.parametrize("f_hz", [20.0, 100.0, 200.0])
def test_small_sine_gain_and_phase(rig, f_hz):
    # A small sine about 0.3: amplitude ratio and phase of the spool after the transient,
    # against the transfer function; at 100 Hz (the bandwidth) -3 dB and -90 degrees.
    n = round(0.2 / DT)
    tt = np.arange(n) * DT
    u = 0.3 + 0.05 * np.sin(2 * math.pi * f_hz * (tt + 0.5 * DT))
    t, s, _ = _spool_response(rig, u, s0=0.3)
    keep = t >= 0.1   # whole periods after the transient
    z = (s[keep] - 0.3) * np.exp(-2j * math.pi * f_hz * t[keep])
    # input 0.05 sin(w t) = Im(0.05 e^{j w t}): complex amplitude -0.05j (sampled at the
    # middle of each hold, so the hold adds no delay to first order)
    resp = 2 * z.mean() / (-0.05j)
    _, h = signal.freqresp(_second_order(rig), w=[2 * math.pi * f_hz])
    assert abs(resp) == pytest.approx(abs(h[0]), rel=5e-3)
    phase = np.angle(resp)
    assert phase == pytest.approx(np.angle(h[0]), abs=5e-3)
    if f_hz == 100.0:
        assert 20 * math.log10(abs(resp)) == pytest.approx(-3.0, abs=0.2)
        assert math.degrees(phase) == pytest.approx(-90.0, abs=0.5)


def test_full_stroke_takes_at_least_the_stroke_time(rig):
    # -1 -> +1 on the shipped valve: the spool never moves faster than 2 / t_stroke, so the
    # full stroke takes at least t_stroke (3 ms). The 100 Hz dynamics alone would already
    # peak at 577 1/s (< 667): the limit caps that peak a little (543 1/s, 5.3 ms to +1).
    v = rig.valves[0]
    v_max = 2.0 / v.spool_full_stroke_s
    t, s, w = _spool_response(rig, np.full(1000, 1.0), s0=-1.0)
    assert np.abs(w).max() <= v_max * (1 + 1e-9)
    assert t[np.argmax(s >= 1.0)] >= v.spool_full_stroke_s
    _, y = signal.step(_second_order(rig), T=t)
    assert np.abs(w).max() < 0.99 * np.abs(np.gradient(2.0 * y, t)).max()


@pytest.mark.parametrize("stroke_ms", [6.0, 10.0])
def test_slew_limit_on_a_slow_valve(rig, stroke_ms):
    # A valve whose drive allows a full stroke in 6 or 10 ms only: the spool travels at
    # the slew rate, the stroke takes longer than the linear system would.
    slow = replace(rig, valves=tuple(replace(v, spool_full_stroke_s=stroke_ms * 1e-3)
                                     for v in rig.valves))
    v_max = 2.0 / (stroke_ms * 1e-3)
    t, s, w = _spool_response(slow, np.full(1500, 1.0), s0=-1.0)
    assert np.abs(w).max() <= v_max * (1 + 1e-9)
    # the spool speeds up (velocity loop, 1.1 ms) to the slew rate and travels at it
    assert np.abs(w).max() == pytest.approx(v_max, rel=0.02)
    t_full = t[np.argmax(s >= 1.0)]
    assert t_full >= stroke_ms * 1e-3
    _, y = signal.step(_second_order(slow), T=t)
    assert t[np.argmax(-1.0 + 2.0 * y >= 1.0)] < t_full
    # a small step on the same valve is still the linear 100 Hz response
    t2, s2, _ = _spool_response(slow, np.full(600, 0.1))
    _, y2 = signal.step(_second_order(slow), T=t2)
    assert np.abs(s2 - 0.1 * y2).max() < 1e-5


def test_opening_is_full_at_the_overshoot(rig):
    # The overshoot past |s| = 1 adds no flow: the orifice is fully open at s = 1.
    from tumourmimic.twin import valve_flows
    st = equilibrium_state(rig)
    st[0, SPOOL_A] = 1.0
    full = valve_flows(st, rig)[0, 0]
    st[0, SPOOL_A] = 1.04
    assert valve_flows(st, rig)[0, 0] == pytest.approx(full, rel=1e-12)


def test_first_order_option_is_the_old_lag(rig):
    lag = replace(rig, valves=tuple(replace(v, spool_model="first-order") for v in rig.valves))
    tau = lag.valves[0].spool_time_constant_s
    t, s, w = _spool_response(lag, np.full(500, 0.6))
    np.testing.assert_allclose(s, 0.6 * (1 - np.exp(-t / tau)), atol=1e-9)
    assert np.all(w == 0.0)
    assert lag.valves[0].spool_lag_s == tau
    assert rig.valves[0].spool_lag_s == pytest.approx(2 * 0.7 / (2 * math.pi * 100.0))
