"""Conservation laws and limiting cases of the twin, each checked without the kernels'
own bookkeeping: numpy flow function + quadrature, the ideal-gas law, closed forms."""

from __future__ import annotations

import numpy as np
from scipy.integrate import simpson
from twin_helpers import no_leakage, valve_sequence, with_polytropic_exponent

from tumourmimic.twin import (
    M_A,
    M_B,
    P_A,
    P_B,
    Twin,
    V,
    X,
    Z,
    equilibrium_state,
    simulate_valve_sequence,
    state_derivative,
    valve_flows,
)
from tumourmimic.twin.model import chamber_volumes


def test_air_mass_changes_by_the_integrated_valve_flow(rig):
    # Record every 0.05 ms RK4 step, evaluate the valve flows from the recorded spools and
    # pressures with the numpy model, integrate them by Simpson's rule. (The flow has a
    # kink where the spool leaves the dead zone, so both the quadrature and RK4 are only
    # second order there: 0.1 ms records leave 1.5e-6 of the flow, 0.05 ms 3e-7.)
    u = np.repeat(valve_sequence(400), 20, axis=0)
    res = simulate_valve_sequence(rig, u, 5e-5, step_s=5e-5, sensor_noise=False)
    flows = np.array([valve_flows(s, rig) for s in res.states])          # (N+1, 3, 2)
    integral = simpson(flows, x=res.t_s, axis=0)
    delta = res.states[-1][:, [M_A, M_B]] - res.states[0][:, [M_A, M_B]]
    scale = simpson(np.abs(flows), x=res.t_s, axis=0)
    assert np.all(scale > 1e-7)     # several milligrams moved through every valve
    np.testing.assert_allclose(delta, integral, rtol=0, atol=1e-6 * scale.max())


def test_ideal_gas_law_holds_throughout_with_isothermal_exponent(rig):
    iso = with_polytropic_exponent(rig, 1.0)
    res = simulate_valve_sequence(iso, valve_sequence(1000), 1e-3, sensor_noise=False)
    rt = iso.pneumatics.gas_constant_j_kg_k * iso.pneumatics.supply_temperature_k
    for s in res.states[::10]:
        vol = chamber_volumes(s[:, X], iso)
        np.testing.assert_allclose(s[:, [P_A, P_B]] * vol / rt, s[:, [M_A, M_B]], rtol=1e-9)
    assert np.ptp(res.states[:, :, P_A]) > 2e4     # the pressures did change


def test_closed_valves_without_leakage_keep_the_rig_at_rest(rig):
    tight = no_leakage(rig)       # with gravity: the equilibrium state balances the load
    twin = Twin(tight, sensor_noise=False)
    start = twin.true_state
    assert np.abs(state_derivative(start, np.zeros(6), tight)).max() < 1e-9
    twin.advance(np.zeros(6), 1.0)
    end = twin.true_state
    assert np.abs(end[:, X] - start[:, X]).max() < 1e-12
    assert np.abs(end[:, [P_A, P_B]] - start[:, [P_A, P_B]]).max() < 1e-6
    assert np.abs(end[:, V]).max() < 1e-12


def test_inputs_inside_the_dead_zone_give_only_the_leakage_flow(rig):
    leak = rig.valves[0].leakage_fraction * rig.valves[0].sonic_conductance_max_m3_s_pa
    bound = 2.0 * leak * rig.pneumatics.iso6358_reference_density_kg_m3 \
        * rig.pneumatics.supply_pressure_pa
    for params, lo in ((rig, 1e-3 * bound), (no_leakage(rig), 0.0)):
        twin = Twin(params, sensor_noise=False)
        twin.advance(np.full(6, 0.045), 0.05)        # spools settled inside the 5 % zone
        flows = np.abs(twin.valve_mass_flows())
        assert np.all(flows <= bound) and np.all(flows >= lo), flows


def test_chamber_open_to_supply_settles_at_supply_pressure_against_the_stop(rig):
    twin = Twin(rig, sensor_noise=False)
    u = np.zeros(6)
    u[4], u[5] = 1.0, -1.0         # 3A from supply, 3B to ambient
    twin.advance(u, 1.5)
    s = twin.true_state[2]
    ps, p0 = rig.pneumatics.supply_pressure_pa, rig.pneumatics.ambient_pressure_pa
    stroke = rig.cylinders[2].stroke_m
    assert abs(s[P_A] - ps) < 100.0       # leakage to ambient keeps it a few Pa below
    assert abs(s[P_B] - p0) < 100.0
    # The piston rests on the stop at x = L, pressed in by F / k_stop (~ 30 um).
    net = (rig.cylinders[2].area_a_m2 * s[P_A] - rig.cylinders[2].area_b_m2 * s[P_B]
           - p0 * (rig.cylinders[2].area_a_m2 - rig.cylinders[2].area_b_m2))
    depth = s[X] - stroke
    assert 0.0 < depth < 1e-4
    np.testing.assert_allclose(rig.cylinders[2].end_stop_stiffness_n_m * depth,
                               net - rig.cylinders[2].lugre_sigma0_n_m * s[Z]
                               - rig.cylinders[2].lugre_sigma2_n_s_m * s[V], rtol=0.05)
    assert abs(s[V]) < 1e-6


def test_end_stops_hold_the_piston_on_both_sides(rig):
    for sign, limit in ((+1.0, rig.cylinders[0].stroke_m), (-1.0, 0.0)):
        twin = Twin(rig, sensor_noise=False)
        u = np.zeros(6)
        u[0], u[1] = sign, -sign
        peak = 0.0
        for _ in range(800):
            twin.advance(u, 1e-3)
            x = twin.true_cylinder_positions[0]
            peak = max(peak, sign * (x - limit))
        # Impact overshoot bounded, resting penetration tiny, piston at rest.
        assert peak < 2e-4, peak
        assert abs(twin.true_cylinder_positions[0] - limit) < 5e-5
        assert abs(twin.true_state[0, V]) < 1e-6


def test_blocked_piston_pressure_rise_follows_the_valve_flow(rig):
    # m' = V p' / (n R T) with the piston held, the valve identification experiment.
    twin = Twin(rig, sensor_noise=False)
    twin.clamp_piston(1)
    u = np.zeros(6)
    u[2] = 0.6
    twin.advance(u, 0.02)
    s0 = twin.true_state
    flow = twin.valve_mass_flows()[1, 0]
    h = 1e-5
    twin.advance(u, h)
    s1 = twin.true_state
    assert s1[1, X] == s0[1, X] and s1[1, V] == 0.0
    n = rig.pneumatics.polytropic_exponent
    rt = rig.pneumatics.gas_constant_j_kg_k * rig.pneumatics.supply_temperature_k
    vol = chamber_volumes(s0[:, X], rig)[1, 0]
    np.testing.assert_allclose(vol * (s1[1, P_A] - s0[1, P_A]) / h / (n * rt), flow, rtol=1e-3)
    twin.release_piston(1)
    twin.advance(u, 0.2)
    assert twin.true_cylinder_positions[1] > s0[1, X] + 1e-3   # free again: it moves


def test_equilibrium_state_balances_the_gravity_load(rig):
    s = equilibrium_state(rig)
    assert np.abs(state_derivative(s, np.zeros(6), rig)[:, V]).max() < 1e-9
    assert abs(s[0, P_A] - s[0, P_B]) > 1e3     # cylinder 1 holds the payload (AP axis)
