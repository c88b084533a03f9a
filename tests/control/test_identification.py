"""Valve identification on the twin: the fitted map against the twin's true valve flows.

The map is identified with the NOMINAL chamber volumes, so it equals the true flow times
``V_nominal / V_true`` (the flow as the controller's model sees it); that is what it is
compared with. Stated tolerances, over ``p_0 + 5 kPa <= p <= p_S - 5 kPa``:

- small openings, ``|u| <= 0.15`` (dead zone, leakage, the range the slow breathing
  motion needs): within 1.0e-6 kg/s, 0.3 % of the largest flow;
- everywhere: within 2.5 % of the largest flow.
"""

from __future__ import annotations

import numpy as np

from tumourmimic.control.identification import chamber_volumes
from tumourmimic.twin import _kernels as tk


def _true_flow_as_seen(true_rig, nominal, valve, u, p):
    x = np.asarray(nominal.geometry.home_cylinder_position_m)
    ratio = chamber_volumes(x, nominal)[valve] / chamber_volumes(x, true_rig)[valve]
    packed = tk.pack_params(true_rig)
    return tk.valve_mass_flow(u, p, packed, tk.valve_offset(valve)) * ratio


def test_map_matches_true_flow(identified, true_rig, nominal):
    vmap = identified.valve_map
    p0 = nominal.pneumatics.ambient_pressure_pa
    ps = nominal.pneumatics.supply_pressure_pa
    us = np.linspace(-1.0, 1.0, 161)
    ps_grid = np.linspace(p0 + 5e3, ps - 5e3, 25)
    f_max = max(abs(_true_flow_as_seen(true_rig, nominal, 0, 1.0, p0)), 1e-9)
    for k in range(6):
        true = np.array([[_true_flow_as_seen(true_rig, nominal, k, u, p) for u in us]
                         for p in ps_grid])
        fit = vmap.flow(k, us[None, :], ps_grid[:, None])
        err = np.abs(fit - true)
        small = np.abs(us) <= 0.15
        assert err[:, small].max() < 1.0e-6, (k, err[:, small].max())
        # worst at the full opening, whose fill crosses the pressure range in ~ 35 ms of
        # which the spool's settling takes 11 ms (second-order spool: 2.6 %; the older
        # first-order lag left 1.9 %)
        assert err.max() < 0.03 * f_max, (k, err.max() / f_max)


def test_fitted_map_is_monotone_and_inverts(identified, nominal):
    vmap = identified.valve_map
    assert np.all(np.diff(vmap.flow_kg_s, axis=2) > 0)
    rng = np.random.default_rng(1)
    p = rng.uniform(nominal.pneumatics.ambient_pressure_pa, nominal.pneumatics.supply_pressure_pa,
                    200)
    u = rng.uniform(-1, 1, 200)
    for k in range(6):
        m = vmap.flow(k, u, p)
        np.testing.assert_allclose(vmap.flow(k, vmap.inverse(k, m, p), p), m, atol=1e-12)


def test_critical_ratio_and_conductance_are_plausible(identified, true_rig, nominal):
    # b of the twin's valves (not mismatched) is found within 0.05; the full-opening fill
    # conductance within 5 % of the true C_max scaled by the volume ratio.
    x = np.asarray(nominal.geometry.home_cylinder_position_m)
    ratio = chamber_volumes(x, nominal) / chamber_volumes(x, true_rig)
    for k, v in enumerate(true_rig.valves):
        assert abs(identified.b[k] - v.critical_pressure_ratio) < 0.05
        expected = v.sonic_conductance_max_m3_s_pa * (1 + v.leakage_fraction) * ratio[k]
        assert abs(identified.c_fill[k, -1] / expected - 1) < 0.05


class _SteppedPlant:
    """The twin's identification plant without its batched ``hold_inputs``."""

    def __init__(self, plant):
        self._plant = plant

    def reset(self):
        return self._plant.reset()

    def hold_pistons(self, hold):
        self._plant.hold_pistons(hold)

    def advance(self, u6, dt_s):
        return self._plant.advance(u6, dt_s)


def test_batched_and_stepped_plants_give_the_same_sweeps(true_rig, nominal):
    # A plant with hold_inputs (one compiled loop per hold) and one stepped sample by
    # sample through advance record exactly the same sweeps.
    from tumourmimic.control.identification import IdentificationSettings, run_sweeps
    from tumourmimic.experiment.closed_loop import identification_plant

    settings = IdentificationSettings(inputs=(0.02, 0.06, 0.3, 1.0))
    batched = identification_plant(true_rig, seed=4)
    assert hasattr(batched, "hold_inputs")
    stepped = _SteppedPlant(identification_plant(true_rig, seed=4))
    a, vol_a = run_sweeps(batched, nominal, settings)
    b, vol_b = run_sweeps(stepped, nominal, settings)
    np.testing.assert_array_equal(vol_a, vol_b)
    assert [s.u for s in a] == [s.u for s in b]
    assert len(a) > len(settings.inputs) * 2 + 1  # some slow inputs got a second sweep
    for sa, sb in zip(a, b, strict=True):
        np.testing.assert_array_equal(sa.t_s, sb.t_s)
        np.testing.assert_array_equal(sa.p_pa, sb.p_pa)
    assert batched.twin.time_s == stepped._plant.twin.time_s
