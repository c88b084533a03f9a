"""The gamma-style pass rate on constructed signals whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest

from tumourmimic.report.gamma import gamma_pass_rate, gamma_passes

DT = 1e-3


def _t(n: int) -> np.ndarray:
    return np.arange(n) * DT


def _brute_force(t, ref, true, d, tau, evaluate):
    # the definition, sample by sample
    out = []
    for i in np.flatnonzero(evaluate):
        near = np.abs(t - t[i]) <= tau + 1e-9
        out.append(np.min(np.linalg.norm(true[near] - ref[i], axis=1)) <= d)
    return np.array(out)


def test_a_pure_time_lag_within_the_time_tolerance_passes_everywhere() -> None:
    t = _t(4000)
    ref = np.stack([np.zeros_like(t), 2 * np.sin(2 * np.pi * t / 4.0),
                    6 * np.sin(2 * np.pi * t / 4.0)], axis=1)
    lag = 0.08  # 80 ms, a large error in position (up to 0.8 mm on CC)
    true = np.stack([np.zeros_like(t), 2 * np.sin(2 * np.pi * (t - lag) / 4.0),
                     6 * np.sin(2 * np.pi * (t - lag) / 4.0)], axis=1)
    assert np.max(np.linalg.norm(true - ref, axis=1)) > 0.5  # fails a plain distance test
    inner = (t > 0.2) & (t < 3.8)
    assert gamma_pass_rate(t, ref, true, distance_tol=0.01, time_tol_s=0.1,
                           evaluate=inner) == 1.0
    # with a time tolerance shorter than the lag most samples fail
    assert gamma_pass_rate(t, ref, true, distance_tol=0.01, time_tol_s=0.05,
                           evaluate=inner) < 0.2


@pytest.mark.parametrize(("offset", "expected"), [(0.4, 1.0), (0.6, 0.0)])
def test_a_constant_offset_passes_exactly_when_it_is_within_the_distance(offset: float,
                                                                         expected: float):
    t = _t(1000)
    ref = np.stack([np.sin(t), np.cos(t), t], axis=1)
    true = ref + np.array([0.0, offset, 0.0])
    assert gamma_pass_rate(t, ref, true, distance_tol=0.5, time_tol_s=0.1) == expected


def test_a_short_spike_fails_only_where_the_window_sees_nothing_but_the_spike() -> None:
    n = 1000
    t = _t(n)
    ref = np.zeros((n, 1))
    true = np.zeros((n, 1))
    true[100:110] = 2.0  # 10 samples 2 mm off
    # no time tolerance: the 10 spike samples fail
    p0 = gamma_passes(t, ref, true, distance_tol=0.5, time_tol_s=0.0)
    assert np.flatnonzero(~p0).tolist() == list(range(100, 110))
    # +-3 samples: sample i fails iff [i-3, i+3] lies inside [100, 109]: i = 103..106
    p3 = gamma_passes(t, ref, true, distance_tol=0.5, time_tol_s=3 * DT)
    assert np.flatnonzero(~p3).tolist() == [103, 104, 105, 106]
    # +-5 samples or more: every window reaches a good sample
    assert gamma_passes(t, ref, true, distance_tol=0.5, time_tol_s=5 * DT).all()
    assert gamma_pass_rate(t, ref, true, distance_tol=0.5, time_tol_s=3 * DT) == 0.996


def test_the_window_stops_at_the_edges_of_the_record() -> None:
    n = 50
    t = _t(n)
    ref = np.zeros((n, 1))
    true = np.zeros((n, 1))
    true[:5] = 1.0  # the first 5 samples off; sample 0's window holds samples 0..3
    p = gamma_passes(t, ref, true, distance_tol=0.5, time_tol_s=3 * DT)
    assert np.flatnonzero(~p).tolist() == [0, 1]


def test_the_vectorised_test_equals_the_definition_on_a_noisy_lagging_path() -> None:
    rng = np.random.default_rng(3)
    n = 3000
    t = _t(n)
    ref = np.stack([np.sin(2 * np.pi * t / 3 + k) * a for k, a in enumerate((1, 3, 8))],
                   axis=1)
    true = np.roll(ref, 40, axis=0) + rng.normal(0, 0.15, ref.shape)
    evaluate = rng.random(n) < 0.3
    fast = gamma_passes(t, ref, true, distance_tol=0.2, time_tol_s=0.01, evaluate=evaluate)
    slow = _brute_force(t, ref, true, 0.2, 0.01, evaluate)
    assert fast.shape == slow.shape
    assert 0.05 < fast.mean() < 0.95  # a case that is neither all pass nor all fail
    assert np.array_equal(fast, slow)


def test_uneven_sampling_and_bad_tolerances_are_refused() -> None:
    t = np.array([0.0, 0.001, 0.003])
    r = np.zeros((3, 1))
    with pytest.raises(ValueError, match="uniformly"):
        gamma_passes(t, r, r, distance_tol=0.5, time_tol_s=0.1)
    with pytest.raises(ValueError):
        gamma_passes(_t(3), r, r, distance_tol=0.0, time_tol_s=0.1)
