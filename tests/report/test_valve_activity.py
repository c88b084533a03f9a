"""Valve-activity metric on synthetic signals with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from tumourmimic.report.valve_activity import DEFAULT_LIMIT, valve_activity

DT = 1e-3


def test_constant_input_is_quiet():
    a = valve_activity(np.full((1000, 6), 0.3), DT)
    assert np.all(a.mean_abs_du == 0.0)
    assert np.all(a.reversals_per_s == 0.0)
    assert np.allclose(a.hf_rms, 0.0)


def test_bang_bang_chatter():
    # +1, -1, +1 ... : |du| = 2 every sample, a reversal every sample.
    u = np.where(np.arange(1000) % 2 == 0, 1.0, -1.0)
    a = valve_activity(u, DT)
    assert a.mean_abs_du[0] == pytest.approx(2.0)
    assert a.reversals_per_s[0] == pytest.approx(999.0)
    assert a.hf_rms[0] == pytest.approx(1.0, rel=1e-9)  # all power at Nyquist
    assert a.worst_mean_abs_du > DEFAULT_LIMIT


def test_slow_sine_passes_and_its_figures():
    # 0.25 Hz, amplitude 0.5, 8 s: |du| mean = 4 A f T, two reversals per period.
    t = np.arange(8000) * DT
    u = 0.5 * np.sin(2 * np.pi * 0.25 * t + 0.5)
    a = valve_activity(u, DT)
    assert a.mean_abs_du[0] == pytest.approx(4 * 0.5 * 0.25 * DT, rel=1e-2)
    assert a.reversals_per_s[0] == pytest.approx(4 / 8.0)
    assert a.hf_rms[0] < 1e-3
    assert a.worst_mean_abs_du < DEFAULT_LIMIT


def test_dead_zone_dither_is_not_a_reversal_but_excursions_are():
    u = np.zeros(1000)
    u[::2] = 0.04                        # dither inside the dead zone 0.05
    a = valve_activity(u, DT, dead_zone=0.05)
    assert a.reversals_per_s[0] == 0.0
    assert a.mean_abs_du[0] == pytest.approx(0.04, rel=1e-2)
    u2 = np.array([0.2, 0.0, 0.0, -0.2, 0.0, 0.3, 0.4])  # + -> - -> +: two reversals
    assert valve_activity(u2, 1.0).reversals_per_s[0] == pytest.approx(2 / 7)


def test_hf_rms_separates_bands():
    t = np.arange(4000) * DT
    u = np.column_stack([0.3 * np.sin(2 * np.pi * 1.0 * t), 0.3 * np.sin(2 * np.pi * 100.0 * t)])
    a = valve_activity(u, DT, cutoff_hz=20.0)
    assert a.hf_rms[0] < 1e-6
    assert a.hf_rms[1] == pytest.approx(0.3 / np.sqrt(2), rel=1e-6)
    assert a.summary()["hf_rms"] == pytest.approx(a.hf_rms[1])


@pytest.mark.parametrize("bad", [np.zeros(1), np.zeros((1, 6)), np.array([0.0, np.nan])])
def test_rejects_bad_input(bad):
    with pytest.raises(ValueError):
        valve_activity(bad, DT)


def test_rejects_bad_dt():
    with pytest.raises(ValueError):
        valve_activity(np.zeros(10), 0.0)
