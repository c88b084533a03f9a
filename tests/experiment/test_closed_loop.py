"""The compiled closed loop: controller (control/) against the twin, judged on the truth."""

from __future__ import annotations

import numpy as np
import pytest

from tumourmimic.control.cascaded import CascadedController
from tumourmimic.control.identification import nominal_valve_map
from tumourmimic.control.pid import PIDController
from tumourmimic.control.tuning import default_motion_flag
from tumourmimic.experiment.closed_loop import (
    ClosedLoop,
    identification_plant,
    identify_on_twin,
    simulate_closed_loop,
)
from tumourmimic.rig import load_rig
from tumourmimic.rig.kinematics import cylinder_flag_from_end_effector
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch

NOMINAL = load_rig()
TRUE = apply_mismatch(NOMINAL, ParameterMismatch(), seed=0)


def _flag(duration_s: float) -> np.ndarray:
    t = np.arange(round(duration_s * 1000)) * 1e-3
    return cylinder_flag_from_end_effector(default_motion_flag(t), NOMINAL.geometry)


@pytest.fixture(scope="module")
def valve_map():
    return identify_on_twin(TRUE, NOMINAL, seed=3).valve_map


def test_cascaded_tracks_the_default_motion(valve_map):
    """6 s of the default motion, judged after the first period on the TRUE end effector.

    A short run (the shipped figures come from 'tumourmimic run'). The shipped profile
    keeps its valves inside the valve-duty budget, which costs accuracy against the
    stick-slip (about 0.15 mm RMS on the default motion; see the README's profiles).
    """
    res = simulate_closed_loop(TRUE, CascadedController(NOMINAL, valve_map), _flag(6.0),
                               seed=0)
    rms, peak = res.rms_max_mm(settle_s=4.0)
    print(f'cascaded 6 s: rms {rms:.4f} max {peak:.4f}')
    assert rms < 0.3 and peak < 0.8
    assert res.r_true.shape == (6000, 3) and res.u.shape == (6000, 6)
    assert np.all(np.abs(res.u) <= 1.0)
    # the estimated disturbance is of the size of the friction and load forces
    assert 0.5 < np.max(np.abs(res.f_u_hat)) < 20.0


def test_pid_tracks_with_antisymmetric_valves():
    """The PID drives the two valves of a cylinder in opposite directions and tracks.

    Under the valve-duty budget the shipped PID is about as accurate as the cascaded
    controller on the default motion (README, profiles), so no ordering is asserted.
    """
    pid = simulate_closed_loop(TRUE, PIDController(NOMINAL), _flag(6.0), seed=0)
    np.testing.assert_allclose(pid.u[:, 1::2], -pid.u[:, 0::2])
    rms, peak = pid.rms_max_mm(settle_s=4.0)
    print(f'pid 6 s: rms {rms:.4f} max {peak:.4f}')
    assert rms < 0.3 and peak < 0.8


def test_consecutive_runs_equal_one_long_run():
    flag = _flag(1.0)
    vmap = nominal_valve_map(NOMINAL)
    one = ClosedLoop(TRUE, CascadedController(NOMINAL, vmap), seed=5)
    one.restart(flag[0, 0])
    whole = one.run(flag)
    two = ClosedLoop(TRUE, CascadedController(NOMINAL, vmap), seed=5)
    two.restart(flag[0, 0])
    first = two.run(flag[:, :400])
    second = two.run(flag[:, 400:])
    np.testing.assert_array_equal(np.concatenate([first.x_true, second.x_true]), whole.x_true)
    np.testing.assert_array_equal(np.concatenate([first.u, second.u]), whole.u)
    assert two.time_s == pytest.approx(1.0)


def test_start_at_rest_on_the_reference():
    flag = _flag(0.2)
    res = simulate_closed_loop(TRUE, PIDController(NOMINAL), flag, seed=1)
    np.testing.assert_allclose(res.x_true[0], flag[0, 0], atol=1e-9)
    # measured positions are the true ones up to encoder quantisation and sensor noise
    assert np.max(np.abs(res.x_meas - res.x_true)) < 3e-5


def test_identification_plant_holds_the_pistons():
    plant = identification_plant(TRUE, seed=0)
    s0 = plant.reset()
    plant.hold_pistons(True)
    for _ in range(50):
        s = plant.advance(np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0]), 1e-3)
    assert np.allclose(s[:3], s0[:3], atol=2e-5)   # positions held despite the force
    assert s[3] > s0[3] + 1e4 and s[4] < s0[4] - 1e4
