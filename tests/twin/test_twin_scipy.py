"""The compiled RK4 twin against scipy's Radau on the numpy model (independent code)."""

from __future__ import annotations

import numpy as np
import pytest
from twin_helpers import radau_reference, valve_sequence

from tumourmimic.twin import P_A, P_B, X, equilibrium_state, simulate_valve_sequence


def _compare(rig, n: int, step_s: float = 1e-4) -> tuple[float, float]:
    u = valve_sequence(n)
    state0 = equilibrium_state(rig)
    ref = radau_reference(rig, state0, u, 1e-3)
    res = simulate_valve_sequence(rig, u, 1e-3, step_s=step_s, state0=state0,
                                  sensor_noise=False)
    dx = float(np.abs(res.states[:, :, X] - ref[:, :, X]).max())
    dp = float(np.abs(res.states[:, :, [P_A, P_B]] - ref[:, :, [P_A, P_B]]).max())
    # The sequence must actually exercise the model: travel, reversals, pressure swings.
    travel = np.ptp(ref[:, :, X], axis=0)
    assert np.all(travel > 0.5e-3 if n >= 1000 else travel > 0.2e-3), travel
    return dx, dp


def test_rk4_matches_radau_short(rig):
    dx, dp = _compare(rig, 250)
    assert dx < 1e-7 and dp < 1.0, (dx, dp)


@pytest.mark.slow
def test_rk4_matches_radau_2s_open_loop_sequence(rig):
    """A 2 s open-loop valve sequence, 1 ms samples, within 1 um and 100 Pa."""
    dx, dp = _compare(rig, 2000)
    assert dx < 1e-6, f"position differs by {dx * 1e6:.4f} um"
    assert dp < 100.0, f"pressure differs by {dp:.3f} Pa"
