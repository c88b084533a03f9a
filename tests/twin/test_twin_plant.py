"""The plant interface of the twin: reset, advance, read_sensors, truth, clamping, errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from tumourmimic.cli import main
from tumourmimic.rig.ports import N_SENSORS
from tumourmimic.twin import (
    NSTATE,
    P_A,
    Twin,
    TwinError,
    V,
    X,
    simulate_valve_sequence,
    state_derivative,
)


def test_reset_starts_at_rest_at_home_balancing_the_load(rig):
    twin = Twin(rig, seed=1)
    s = twin.true_state
    assert s.shape == (3, NSTATE)
    np.testing.assert_array_equal(s[:, X], rig.geometry.home_cylinder_position_m)
    np.testing.assert_allclose(twin.true_end_effector, 0.0, atol=1e-15)
    assert np.abs(state_derivative(s, np.zeros(6), rig)[:, V]).max() < 1e-9
    assert twin.time_s == 0.0
    x_c = np.array([0.02, 0.03, 0.01])
    readings = twin.reset(x_c)
    assert readings.shape == (N_SENSORS,)
    np.testing.assert_array_equal(twin.true_cylinder_positions, x_c)
    assert np.abs(state_derivative(twin.true_state, np.zeros(6), rig)[:, V]).max() < 1e-9


def test_advance_keeps_time_and_returns_readings(rig):
    twin = Twin(rig)
    u = np.zeros(6)
    u[0] = 0.5
    for _ in range(5):
        r = twin.advance(u, 2e-3)
    assert r.shape == (9,)
    assert twin.time_s == pytest.approx(0.01)
    assert twin.true_state[0, P_A] > Twin(rig).true_state[0, P_A] + 1e3


def test_sample_length_not_a_multiple_of_the_step(rig):
    # 1.25 ms at a 0.1 ms step: 13 equal steps of ~0.096 ms; same end state as one sample
    # integrated with that step explicitly.
    u = np.full(6, 0.3)
    a = Twin(rig, sensor_noise=False)
    a.advance(u, 1.25e-3)
    b = simulate_valve_sequence(rig, u[None, :], 1.25e-3, step_s=1.25e-3 / 13,
                                sensor_noise=False)
    np.testing.assert_array_equal(a.true_state, b.states[-1])


def test_true_state_is_a_copy(rig):
    twin = Twin(rig)
    s = twin.true_state
    s[:] = 0.0
    assert twin.true_state[0, P_A] > 1e5


def test_clamp_at_a_position_compresses_the_trapped_air(rig):
    twin = Twin(rig, sensor_noise=False)
    before = twin.true_state[2]
    twin.clamp_piston(2, 0.035)
    after = twin.true_state[2]
    assert twin.clamped() == (False, False, True)
    assert after[X] == 0.035 and after[P_A] < before[P_A] and after[4] > before[4]
    twin.advance(np.array([0, 0, 0, 0, 1.0, -1.0]), 0.2)
    assert twin.true_cylinder_positions[2] == 0.035
    twin.reset()
    assert twin.clamped() == (False, False, False)


@pytest.mark.parametrize("call", [
    lambda t: t.advance(np.zeros(5), 1e-3),
    lambda t: t.advance(np.array([0, 0, 0, 0, 0, np.nan]), 1e-3),
    lambda t: t.advance(np.zeros(6), 0.0),
    lambda t: t.reset(np.array([0.0, 0.06, 0.0])),
    lambda t: t.clamp_piston(3),
    lambda t: t.clamp_piston(0, -0.01),
])
def test_invalid_requests_raise_twin_error(rig, call):
    with pytest.raises(TwinError):
        call(Twin(rig))


def test_invalid_sequence_and_step(rig):
    with pytest.raises(TwinError):
        simulate_valve_sequence(rig, np.zeros((10, 5)), 1e-3)
    with pytest.raises(TwinError):
        Twin(rig, step_s=0.0)


def test_cli_demo_writes_the_figure_and_json(tmp_path):
    out = tmp_path / "demo.png"
    result = CliRunner().invoke(main, ["twin", "--demo", "--plot", str(out), "--json",
                                       "--duration", "0.5"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert summary["final_pressure_a_bar_gauge"] > 1.5
    assert summary["final_position_mm"] > summary["start_position_mm"] + 1.0
    assert not [p for p in tmp_path.iterdir() if p.name != "demo.png"]   # no temp files


def test_cli_without_demo_is_a_usage_error():
    result = CliRunner().invoke(main, ["twin"])
    assert result.exit_code == 2
    assert "--demo" in result.output


def test_hold_inputs_equals_advance_calls(rig):
    # Same states, readings, noise stream and time as sample-by-sample advance calls,
    # also across a noise block boundary (1024 readings) and mixed with advance after it.
    u = np.array([0.4, -0.3, 0.2, -0.1, 0.05, 0.0])
    a = Twin(rig, seed=3)
    b = Twin(rig, seed=3)
    a.advance(u, 1e-3)
    b.advance(u, 1e-3)
    steps = np.array([a.advance(u, 1e-3) for _ in range(1500)])
    held = b.hold_inputs(u, 1e-3, 1500)
    np.testing.assert_array_equal(held, steps)
    np.testing.assert_array_equal(b.true_state, a.true_state)
    np.testing.assert_array_equal(b.read_sensors(), a.read_sensors())
    assert b.time_s == a.time_s
    np.testing.assert_array_equal(b.advance(-u, 1e-3), a.advance(-u, 1e-3))


def test_hold_inputs_stops_when_the_watched_readings_have_moved(rig):
    # Blocked pistons, chamber 1A filled from rest: stops at the first sample past
    # ``after`` where the 1A reading is 0.5 bar above its start, as the loop would.
    twin = Twin(rig, sensor_noise=False)
    twin.clamp_piston(0)
    start = twin.read_sensors()
    u = np.zeros(6)
    u[0] = 1.0
    ref = Twin(rig, sensor_noise=False)
    ref.clamp_piston(0)
    rows = []
    for k in range(2000):
        rows.append(ref.advance(u, 1e-3))
        if k > 5 and abs(rows[-1][3] - start[3]) >= 0.5e5:
            break
    held = twin.hold_inputs(u, 1e-3, 2000, watch=[3], span=0.5e5, after=5)
    assert 6 < held.shape[0] < 2000
    np.testing.assert_array_equal(held, np.array(rows))
    assert twin.time_s == ref.time_s
    # nothing watched, or an unreachable span: every sample is done
    assert twin.hold_inputs(u, 1e-3, 30).shape == (30, N_SENSORS)
    assert twin.hold_inputs(u, 1e-3, 30, watch=[3], span=1e9).shape == (30, N_SENSORS)
    assert twin.hold_inputs(u, 1e-3, 0).shape == (0, N_SENSORS)


def test_hold_inputs_rejects_bad_arguments(rig):
    twin = Twin(rig)
    with pytest.raises(TwinError):
        twin.hold_inputs(np.zeros(5), 1e-3, 3)
    with pytest.raises(TwinError):
        twin.hold_inputs(np.zeros(6), 0.0, 3)
    with pytest.raises(TwinError):
        twin.hold_inputs(np.zeros(6), 1e-3, -1)
    with pytest.raises(TwinError):
        twin.hold_inputs(np.zeros(6), 1e-3, 3, watch=[9])
