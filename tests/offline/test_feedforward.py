"""The plan's feedforward against independent references: the twin's equilibrium and
its own (trigonometric) load model, eq. (4) and the chamber equation."""

from __future__ import annotations

import numpy as np
import pytest

from tumourmimic.control.feedforward import flatness_feedforward
from tumourmimic.control.parameters import load_controller_params
from tumourmimic.control.valve_map import ValveMap
from tumourmimic.rig import load_rig
from tumourmimic.twin import model as twin_model


@pytest.fixture(scope="module")
def nominal():
    return load_rig()


@pytest.fixture(scope="module")
def linear_map(nominal):
    # a strictly monotone map (flow proportional to u beyond a small slope) is enough to
    # check the inverse: the test reads the flow back through the same table
    u = np.linspace(-1.0, 1.0, 41)
    p = np.linspace(1.0e5, 7.0e5, 7)
    flow = np.broadcast_to(2e-4 * u, (6, p.size, u.size)).copy()
    return ValveMap(u, p, flow)


def _force(nominal, p_d):
    out = []
    for i, cyl in enumerate(nominal.cylinders):
        p0 = nominal.pneumatics.ambient_pressure_pa
        out.append(cyl.area_a_m2 * p_d[:, 2 * i] - cyl.area_b_m2 * p_d[:, 2 * i + 1]
                   - p0 * (cyl.area_a_m2 - cyl.area_b_m2))
    return np.column_stack(out)


def test_at_rest_the_pressures_hold_the_load_the_twin_computes(nominal, linear_map):
    x0 = np.array(nominal.geometry.home_cylinder_position_m)
    flag = np.zeros((4, 50, 3))
    flag[0] = x0
    ff = flatness_feedforward(flag, nominal, load_controller_params(), linear_map)
    f_twin = twin_model.load_forces(x0, nominal)  # the twin's own load model
    assert np.allclose(_force(nominal, ff.p_d_pa)[-1], f_twin, rtol=1e-9, atol=1e-9)
    assert np.allclose(ff.force_n[-1], f_twin, rtol=1e-9, atol=1e-9)
    assert np.all(ff.dp_d_pa_s == 0.0)
    assert np.allclose(ff.u_ff, 0.0, atol=1e-12)  # no flow needed at rest


def test_along_a_motion_eq4_and_the_chamber_flow_hold(nominal, linear_map):
    params = load_controller_params()
    dt = params.rates.dt_s
    t = np.arange(2000) * dt
    w = 2 * np.pi * 0.5
    x0 = np.array(nominal.geometry.home_cylinder_position_m)
    amp = np.array([2e-3, 1e-3, 5e-3])
    s, c = np.sin(w * t)[:, None], np.cos(w * t)[:, None]
    flag = np.stack([x0 + amp * s, amp * w * c, -amp * w**2 * s, -amp * w**3 * c])
    ff = flatness_feedforward(flag, nominal, params, linear_map)
    masses = np.array([cyl.reduced_mass_kg for cyl in nominal.cylinders])
    loads = np.array([twin_model.load_forces(x, nominal) for x in flag[0]])
    # eq. (4) along the reference: A_A p_A - A_B p_B - p0 (A_A - A_B) = m x'' + F_load
    assert np.allclose(_force(nominal, ff.p_d_pa), masses * flag[2] + loads, rtol=1e-9,
                       atol=1e-6)
    # the flow the valve input asks for (spool settled: u ~ s) fills chamber 3A as the
    # polytropic chamber equation says: m' = (V p' / n + p V') / (R T)
    pn = nominal.pneumatics
    cyl = nominal.cylinders[2]
    vol = cyl.dead_volume_a_m3 + cyl.area_a_m2 * flag[0, :, 2]
    mdot = (vol * ff.dp_d_pa_s[:, 4] / pn.polytropic_exponent
            + ff.p_d_pa[:, 4] * cyl.area_a_m2 * flag[1, :, 2]) / (
        pn.gas_constant_j_kg_k * pn.supply_temperature_k)
    u_needed = mdot / 2e-4
    # the controller's spool model lags by its time constant: compare where it settled
    tau = nominal.valves[4].spool_time_constant_s
    lag = round(tau / dt)
    assert np.max(np.abs(ff.u_ff[200:-lag, 4] - u_needed[200:-lag])) < 0.05 * np.max(
        np.abs(u_needed))
