"""Valve map tables: monotone inverse round trip, TOML round trip, file validation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tumourmimic.control.identification import nominal_valve_map
from tumourmimic.control.valve_map import ValveMap, load_valve_map, parse_valve_map
from tumourmimic.errors import ControllerParameterError
from tumourmimic.rig import load_rig

NOMINAL = load_rig()
VMAP = nominal_valve_map(NOMINAL)
P0 = NOMINAL.pneumatics.ambient_pressure_pa
PS = NOMINAL.pneumatics.supply_pressure_pa


def test_tables_strictly_monotone_in_u():
    assert np.all(np.diff(VMAP.flow_kg_s, axis=2) > 0)


@settings(max_examples=200, deadline=None)
@given(u=st.floats(-1.0, 1.0), p=st.floats(P0, PS), valve=st.integers(0, 5))
def test_inverse_round_trips_the_flow(u, p, valve):
    # f(f^-1(m)) = m for every flow the valve can give at that pressure
    m = float(VMAP.flow(valve, u, p))
    u_back = float(VMAP.inverse(valve, m, p))
    assert abs(float(VMAP.flow(valve, u_back, p)) - m) <= 1e-12 + 1e-9 * abs(m)
    # and outside the flat dead zone also u itself comes back
    if abs(u) > 0.06 and P0 + 5e3 < p < PS - 5e3:
        assert abs(u_back - u) < 1e-6


def test_inverse_saturates_beyond_the_range():
    p = 2.0e5
    assert VMAP.inverse(0, 1.0, p) == 1.0
    assert VMAP.inverse(0, -1.0, p) == -1.0


def test_toml_round_trip(tmp_path):
    path = tmp_path / "valves.toml"
    VMAP.save(path)
    back = load_valve_map(path)
    np.testing.assert_allclose(back.u_grid, VMAP.u_grid, rtol=0, atol=1e-6)
    np.testing.assert_allclose(back.flow_kg_s, VMAP.flow_kg_s, rtol=1e-6, atol=1e-15)
    assert back.info["method"] == VMAP.info["method"]


def test_bad_files_name_the_problem(tmp_path):
    text = VMAP.to_toml()
    with pytest.raises(ControllerParameterError, match="format"):
        parse_valve_map(text.replace("tumourmimic valve map 1", "other"), "v.toml")
    with pytest.raises(ControllerParameterError) as err:
        parse_valve_map(text.replace("[valve.2B]", "[valve.2X]"), "v.toml")
    assert "valve.2B" in err.value.source
    with pytest.raises(ControllerParameterError, match="file not found"):
        load_valve_map(tmp_path / "missing.toml")


def test_non_monotone_table_is_refused():
    flow = VMAP.flow_kg_s.copy()
    flow[3, 5, 10] = flow[3, 5, 12]
    with pytest.raises(ControllerParameterError, match="strictly"):
        ValveMap(VMAP.u_grid, VMAP.p_grid_pa, flow)
