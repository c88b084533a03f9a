"""Smooth valve commands: continuous valve inverse, and the shipped gains under the limit."""

from __future__ import annotations

import numpy as np
import pytest

from tumourmimic.control.identification import nominal_valve_map
from tumourmimic.control.parameters import load_controller_params
from tumourmimic.control.pressure_loop import valve_inverse_smooth
from tumourmimic.control.tuning import DEFAULT_SETTLE_S, default_motion_flag
from tumourmimic.experiment.closed_loop import make_controller, simulate_closed_loop
from tumourmimic.report.valve_activity import DEFAULT_LIMIT, valve_activity
from tumourmimic.rig import kinematics


def test_smooth_inverse_is_continuous_through_zero_flow(nominal):
    table = nominal_valve_map(nominal).packed()
    p = 2.0e5
    eps = 0.3
    flows = np.linspace(-2e-4, 2e-4, 4001)
    u = np.array([valve_inverse_smooth(table, 0, m, p, eps) for m in flows])
    assert np.all(np.diff(u) >= -1e-12)                      # monotone
    assert np.max(np.abs(np.diff(u))) < 0.01                 # no jump across the dead zone
    assert valve_inverse_smooth(table, 0, 0.0, p, eps) == pytest.approx(0.0, abs=1e-12)
    plain = np.array([valve_inverse_smooth(table, 0, m, p, 0.0) for m in flows])
    assert np.max(np.abs(np.diff(plain))) > 0.05             # the plain inverse jumps


@pytest.mark.parametrize("kind", ["cascaded", "pid"])
def test_valve_friendly_gains_keep_valve_activity_below_limit(kind, nominal, true_rig,
                                                             identified):
    params = load_controller_params(profile="valve-friendly")
    dt = params.rates.dt_s
    t = np.arange(round(2.0 * DEFAULT_SETTLE_S / dt)) * dt
    flag = kinematics.cylinder_flag_from_end_effector(default_motion_flag(t), nominal.geometry)
    ctrl = make_controller(kind, nominal, params, identified.valve_map)
    res = simulate_closed_loop(true_rig, ctrl, flag, seed=3)
    judged = res.u[res.t_s >= DEFAULT_SETTLE_S]
    act = valve_activity(judged, dt)
    assert act.worst_mean_abs_du < DEFAULT_LIMIT
    assert np.all(np.isfinite(res.r_true))
