"""The frozen-pressure check: a repeated reading trips only when the chamber model says
it should have moved (valve flow against the piston's volume change).

The expected trip sample is computed here, from the chamber equation
``p' = (n / V) (R T f - p V')`` and the check's stated rule, with the flow ``f`` looked up
in the valve map (:meth:`ValveMap.flow`, the lookup the controller uses too).
"""

from __future__ import annotations

import numpy as np
import pytest

from tumourmimic.control import supervisor as sv
from tumourmimic.rig.kinematics import t1
from tumourmimic.rig.ports import N_SENSORS, SENSOR_PRESSURE0, SENSOR_X3

DT = 1e-3
P_HOLD = 2.6e5   # Pa abs, a chamber pressure at the shipped operating level
CH_3A = 4


def _sensors(nominal, x3: float) -> np.ndarray:
    """Readings at the home pose of cylinders 1 and 2, cylinder 3 at ``x3`` (m)."""
    x_c = np.array(nominal.geometry.home_cylinder_position_m, dtype=float)
    s = np.empty(N_SENSORS)
    s[:3] = t1(x_c, nominal.geometry)
    s[SENSOR_X3] = x3
    s[SENSOR_PRESSURE0:SENSOR_PRESSURE0 + 6] = P_HOLD
    return s


def _run(nominal, table, u3a: float, velocity: float, samples: int):
    """Chamber 3A's reading constant, valve 3A driven at ``u3a``, cylinder 3 moving at
    ``velocity`` (m/s); the other readings alternate by one quantum (live sensors: their
    closed chambers leak, and 3B is compressed by the motion). Returns the supervisor
    state after ``samples`` samples or at the trip, and the sample index of the trip
    (None)."""
    params = sv.pack_supervisor_params(nominal, DT)
    state = sv.new_supervisor_state()
    x0 = nominal.geometry.home_cylinder_position_m[2]
    sv.supervisor_reset(state, params, _sensors(nominal, x0))
    x_d = np.array(nominal.geometry.home_cylinder_position_m, dtype=float)
    for k in range(1, samples + 1):
        x3 = x0 + velocity * k * DT
        x_d[2] = x3
        u = np.zeros(6)
        u[CH_3A] = u3a
        s = _sensors(nominal, x3)
        live = [j for j in range(6) if j != CH_3A]
        s[[SENSOR_PRESSURE0 + j for j in live]] += 50.0 * (k % 2)
        if sv.supervisor_step(state, params, table, k * DT, s, x_d, u):
            return state, k
    return state, None


def _chamber_terms(nominal, vmap, u: float, p: float = P_HOLD):
    """Chamber 3A at the home position of cylinder 3: ``(scale, rt)`` with ``scale = n /
    V`` (1/m^3) and ``R T_S`` (J/kg); and the flow ``f(u, p)`` (kg/s)."""
    pn, cyl = nominal.pneumatics, nominal.cylinders[2]
    x = nominal.geometry.home_cylinder_position_m[2]
    volume = cyl.dead_volume_a_m3 + cyl.area_a_m2 * x
    rt = pn.gas_constant_j_kg_k * pn.supply_temperature_k
    return pn.polytropic_exponent / volume, rt, float(vmap.flow(CH_3A, u, p))


def _rise_rate(nominal, vmap, u: float, velocity: float) -> float:
    """Pa/s of chamber 3A from the chamber equation at the home position of cylinder 3."""
    scale, rt, mdot = _chamber_terms(nominal, vmap, u)
    return scale * (rt * mdot - P_HOLD * nominal.cylinders[2].area_a_m2 * velocity)


def _expected_trip_sample(nominal, vmap, u: float) -> int:
    """The sample the stated rule names for a reading held from the start, piston at
    rest, the command ``u`` from sample 1 on (the spool follows its first-order lag)."""
    scale, rt, _ = _chamber_terms(nominal, vmap, u)
    a = np.exp(-DT / nominal.valves[CH_3A].spool_lag_s)
    floor = max(sv.FREEZE_FLOOR_QUANTA * nominal.sensors.pressure_resolution_pa,
                sv.FREEZE_FLOOR_PA)
    sens = nominal.sensors
    travel = scale * P_HOLD * nominal.cylinders[2].area_a_m2 * (
        sens.position_resolution_m + 4.0 * sens.position_noise_m)
    leak_step = abs(DT * scale * rt * float(vmap.flow(CH_3A, 0.0, P_HOLD)))
    spool = flow_sum = leak_sum = 0.0
    u_prev = 0.0   # nothing was commanded before the first sample
    for k in range(1, 1000):
        spool = a * spool + (1.0 - a) * u_prev
        flow_sum += DT * scale * rt * float(vmap.flow(CH_3A, spool, P_HOLD))
        leak_sum += leak_step
        band = floor + sv.FREEZE_MODEL_TOLERANCE * abs(flow_sum) + leak_sum + travel
        if k >= sv.FREEZE_SAMPLES and abs(flow_sum) > band:
            return k
        u_prev = u
    raise AssertionError("the rule never trips")


@pytest.mark.parametrize("u", [0.3, 0.055])
def test_a_fed_chamber_at_rest_whose_reading_repeats_trips_when_the_model_says(
        nominal, identified, u):
    vmap = identified.valve_map
    assert _rise_rate(nominal, vmap, u, 0.0) > 0.0
    k_expected = _expected_trip_sample(nominal, vmap, u)
    state, k_trip = _run(nominal, vmap.packed(), u, 0.0, 400)
    trip = sv.describe_trip(state)
    assert trip is not None and trip["name"] == "pressure-frozen", trip
    assert trip["channel"] == "3A"
    assert k_trip == k_expected, (k_trip, k_expected)
    assert "should have changed it by +" in trip["detail"]


def test_a_barely_open_valve_takes_longer_than_the_sample_count(nominal, identified):
    # the band, not the count, decides for a small flow
    assert _expected_trip_sample(nominal, identified.valve_map, 0.055) > 2 * sv.FREEZE_SAMPLES


def test_a_chamber_fed_exactly_as_fast_as_the_piston_enlarges_it_does_not_trip(
        nominal, identified):
    # Without sensor noise a pressure loop holds a chamber within one quantum while its
    # valve is open: the flow fills the growing volume. Such a reading is not frozen.
    vmap = identified.valve_map
    cyl, pn = nominal.cylinders[2], nominal.pneumatics
    velocity = 0.02  # m/s, a breathing-motion speed
    rt = pn.gas_constant_j_kg_k * pn.supply_temperature_k
    mdot = P_HOLD * cyl.area_a_m2 * velocity / rt
    u_bal = float(vmap.inverse(CH_3A, mdot, P_HOLD))
    assert 0.1 < u_bal < 0.9
    assert abs(_rise_rate(nominal, vmap, u_bal, velocity)) < 1e3  # balanced: < 1 kPa/s
    _, k_trip = _run(nominal, vmap.packed(), u_bal, velocity, 300)
    assert k_trip is None
    # the same repeated reading with twice the balancing flow is frozen
    state, k_trip = _run(nominal, vmap.packed(), min(1.0, 2.0 * u_bal), velocity, 300)
    assert k_trip is not None and sv.describe_trip(state)["channel"] == "3A"


@pytest.mark.parametrize("u", [0.0, 0.3])
def test_closed_valves_or_changing_readings_do_not_trip(nominal, identified, u):
    vmap = identified.valve_map
    params = sv.pack_supervisor_params(nominal, DT)
    state = sv.new_supervisor_state()
    x3 = nominal.geometry.home_cylinder_position_m[2]
    x_d = np.array(nominal.geometry.home_cylinder_position_m, dtype=float)
    sv.supervisor_reset(state, params, _sensors(nominal, x3))
    rng = np.random.default_rng(3)
    for k in range(1, 301):
        s = _sensors(nominal, x3)
        if u:
            # a live sensor: 0.2 kPa noise on a 50 Pa grid changes almost every sample
            s[SENSOR_PRESSURE0 + CH_3A] += 50.0 * np.round(rng.normal(0.0, 200.0) / 50.0)
        cmd = np.zeros(6)
        cmd[CH_3A] = u
        assert not sv.supervisor_step(state, params, vmap.packed(), k * DT, s, x_d, cmd), (
            k, sv.describe_trip(state))


def test_the_pid_hands_the_supervisor_a_real_valve_map():
    # The PID law needs no valve model, but the supervisor's chamber model reads the
    # controller's table wherever a chamber's valve input points: the table must be a
    # whole valve map (a short array is read past its end inside the compiled loop).
    from tumourmimic.control.identification import nominal_valve_map
    from tumourmimic.control.pid import PIDController
    from tumourmimic.control.valve_map import ValveMap
    from tumourmimic.rig import load_rig

    nominal = load_rig()
    datasheet = nominal_valve_map(nominal)
    assert np.array_equal(PIDController(nominal).table, datasheet.packed())
    identified = ValveMap(datasheet.u_grid, datasheet.p_grid_pa, 0.8 * datasheet.flow_kg_s,
                          datasheet.info)
    table = PIDController(nominal, valve_map=identified).table
    assert np.array_equal(table, identified.packed())
    assert not np.array_equal(table, datasheet.packed())
