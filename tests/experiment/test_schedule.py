"""The run's timeline: rest at both ends, no step anywhere, the right trial lengths."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tumourmimic.errors import MotionParameterError
from tumourmimic.experiment.schedule import REPLAY_RAMP_S, Schedule
from tumourmimic.motion import load_trace, make_model

RATE = 1000.0


def _pieces(schedule: Schedule) -> list[np.ndarray]:
    pieces = [schedule.lead_in().flag_mm]
    pieces += [schedule.trial(j).flag_mm for j in range(1, schedule.trials + 1)]
    out = schedule.lead_out()
    if out is not None:
        pieces.append(out.flag_mm)
    return pieces


def _assert_continuous(pieces: list[np.ndarray], dt: float) -> None:
    """Across every boundary each derivative changes by no more than one step of the next."""
    for a, b in itertools.pairwise(pieces):
        for order in range(3):
            jump = np.abs(b[order, 0] - a[order, -1])
            # Taylor bound: the change over one sample is about dt times the next derivative
            bound = dt * np.maximum(np.abs(a[order + 1, -1]), np.abs(b[order + 1, 0])) * 1.5 + 1e-9
            assert np.all(jump <= bound), (order, jump, bound)


def test_periodic_run_starts_and_ends_at_rest_without_steps():
    s = Schedule(make_model("seppenwoolde"), RATE, 3)
    pieces = _pieces(s)
    assert s.trial_samples == 4000 and s.lead_s == 4.0
    first, last = pieces[0], pieces[-1]
    np.testing.assert_allclose(first[:, 0], 0.0, atol=1e-12)
    # the sample after the last one is the rest point: extrapolate one step
    np.testing.assert_allclose(last[0, -1], 0.0, atol=1e-6)
    np.testing.assert_allclose(last[1:, -1], 0.0, atol=0.05)  # vs ~30 mm/s^2 in motion
    _assert_continuous(pieces, 1.0 / RATE)


def test_periodic_trials_share_one_reference():
    s = Schedule(make_model("seppenwoolde"), RATE, 3)
    np.testing.assert_allclose(s.trial(1).flag_mm, s.trial(3).flag_mm, atol=1e-9)
    assert s.trial(2).scored.all()


def test_period_not_on_the_sample_grid_is_refused():
    with pytest.raises(MotionParameterError, match="whole number of control samples"):
        Schedule(make_model("sin", tau_s=3.0001), RATE, 2)


def test_trace_replays_start_and_end_at_rest_at_the_segment_start(tmp_path):
    t = np.arange(0, 30, 0.2)
    rows = "\n".join(f"{a:.2f} {np.sin(a):.5f} {8 * np.sin(2 * np.pi * a / 4) + 3:.5f} 0 0 0 0"
                     for a in t)
    path = tmp_path / "trace.txt"
    path.write_text(rows + "\n")
    s = Schedule(load_trace(path), RATE, 2, start_s=1.0, duration_s=20.0)
    assert not s.periodic
    pieces = _pieces(s)
    trial = pieces[1]
    np.testing.assert_allclose(trial[0, 0], s.rest_mm, atol=1e-9)
    np.testing.assert_allclose(trial[1:, 0], 0.0, atol=1e-9)
    # the CC range is centred on home
    pos = trial[0][s.trial(1).scored]
    assert abs(pos[:, 2].max() + pos[:, 2].min()) < 1.0
    scored = s.trial(1).scored
    assert scored.sum() == pytest.approx((20.0 - 2 * REPLAY_RAMP_S) * RATE, abs=2)
    _assert_continuous(pieces, 1.0 / RATE)


def test_segment_past_the_end_is_refused(tmp_path):
    t = np.arange(0, 30, 0.2)
    path = tmp_path / "trace.txt"
    path.write_text("\n".join(f"{a:.2f} 0 {5 * np.sin(a):.4f} 0 0 0 0" for a in t) + "\n")
    with pytest.raises(MotionParameterError, match="past the end"):
        Schedule(load_trace(path), RATE, 1, start_s=20.0, duration_s=20.0)
