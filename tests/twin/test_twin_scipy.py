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


def test_rk4_matches_radau_through_slew_limited_spool_steps(rig):
    # Large input steps (every 8 ms between +-0.8 on alternate valves) on a valve whose
    # drive needs 6 ms for a full stroke: the spools run at their slew limit, the
    # velocity demand saturates and releases, and RK4 still agrees with Radau.
    from dataclasses import replace

    from tumourmimic.twin import SPOOL_A, SPOOL_VA
    slow = replace(rig, valves=tuple(replace(v, spool_full_stroke_s=6e-3) for v in rig.valves))
    n = 64
    k = np.arange(n)
    sign = np.where((k // 8) % 2 == 0, 1.0, -1.0)
    u = np.zeros((n, 6))
    for c in range(3):
        u[:, 2 * c] = 0.8 * sign
        u[:, 2 * c + 1] = -0.8 * sign
    state0 = equilibrium_state(slow)
    ref = radau_reference(slow, state0, u, 1e-3)
    res = simulate_valve_sequence(slow, u, 1e-3, state0=state0, sensor_noise=False)
    assert np.abs(ref[:, :, SPOOL_VA]).max() > 0.95 * 2.0 / 6e-3    # at the slew limit
    # the saturation is a kink of the spool's right-hand side, where a fixed-step RK4 is
    # only first order: 1e-5 of the spool range (0.1 ms steps) is what that leaves
    ds = np.abs(res.states[:, :, SPOOL_A] - ref[:, :, SPOOL_A]).max()
    dx = np.abs(res.states[:, :, X] - ref[:, :, X]).max()
    dp = np.abs(res.states[:, :, [P_A, P_B]] - ref[:, :, [P_A, P_B]]).max()
    assert ds < 3e-5 and dx < 1e-7 and dp < 5.0, (ds, dx, dp)
