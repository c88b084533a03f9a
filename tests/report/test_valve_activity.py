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


# ---------------------------------------------------------------- the valve-duty budget

def test_budget_on_signals_with_known_answers():
    from tumourmimic.report.valve_activity import budget_check
    from tumourmimic.rig.params import ValveBudget
    budget = ValveBudget()
    t = np.arange(4000) * DT
    slow = 0.5 * np.sin(2 * np.pi * 0.25 * t)                      # breathing-like: quiet
    # + a 100 Hz sine of amplitude 0.2: RMS above 20 Hz = 0.2 / sqrt(2) = 0.141 (inside)
    ok = slow + 0.2 * np.sin(2 * np.pi * 100.0 * t)
    # amplitude 0.25: 0.177 (outside)
    loud = slow + 0.25 * np.sin(2 * np.pi * 100.0 * t)
    a_ok = valve_activity(np.stack([slow, ok], axis=1), DT)
    a_loud = valve_activity(loud, DT)
    assert a_ok.hf_rms[0] < 1e-3
    assert a_ok.hf_rms[1] == pytest.approx(0.2 / np.sqrt(2), rel=1e-6)
    assert a_loud.hf_rms[0] == pytest.approx(0.25 / np.sqrt(2), rel=1e-6)
    r_ok = budget_check(a_ok, budget)
    assert r_ok["within_budget"] is True
    assert r_ok["hf_rms"] == pytest.approx(0.2 / np.sqrt(2), rel=1e-6)   # the worst valve
    assert r_ok["hf_rms_max"] == 0.15 and r_ok["reversals_per_s_max"] == 50.0
    assert budget_check(a_loud, budget)["within_budget"] is False


def test_budget_counts_reversals():
    from tumourmimic.report.valve_activity import budget_check
    from tumourmimic.rig.params import ValveBudget
    # A square wave of +-0.5 at f Hz reverses 2 f times per second; at 10 Hz (20/s) within
    # the budget on reversals, at 30 Hz (60/s) not. Its content above 20 Hz is kept out of
    # the way by a budget with a generous hf limit (square waves have odd harmonics).
    t = np.arange(2000) * DT
    budget = ValveBudget(hf_rms_max=1.0)
    for f, n_rev, ok in ((10.0, 20.0, True), (30.0, 60.0, False)):
        u = 0.5 * np.sign(np.sin(2 * np.pi * f * (t + 0.25 * DT)))
        a = valve_activity(u, DT)
        assert a.reversals_per_s[0] == pytest.approx(n_rev, abs=0.5 + 1e-9)
        assert budget_check(a, budget)["within_budget"] is ok


def test_budget_cutoff_must_match():
    from tumourmimic.report.valve_activity import budget_check
    from tumourmimic.rig.params import ValveBudget
    a = valve_activity(np.zeros(100), DT, cutoff_hz=10.0)
    with pytest.raises(ValueError, match="20 Hz"):
        budget_check(a, ValveBudget())
