"""The twin's true rig: drawn reproducibly from the seed, inside the stated ranges."""

from __future__ import annotations

from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tumourmimic.errors import RigParameterError
from tumourmimic.rig import kinematics as kin
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch

MISMATCH = ParameterMismatch(mass=(0.1, 0.3), friction=(0.05, 0.2), conductance=(0.1, 0.2),
                             dead_volume=(0.0, 0.3), supply_pressure=(0.02, 0.05),
                             sensor_noise=(0.1, 0.5))


def rel(true: float, nominal: float) -> float:
    return abs(true / nominal - 1.0)


def inside(value: float, bounds: tuple[float, float]) -> bool:
    lo, hi = bounds
    return lo - 1e-12 <= value <= hi + 1e-12


def test_same_seed_same_rig_other_seed_other_rig(rig):
    a = apply_mismatch(rig, ParameterMismatch(), seed=7)
    b = apply_mismatch(rig, ParameterMismatch(), seed=7)
    c = apply_mismatch(rig, ParameterMismatch(), seed=8)
    assert a == b
    assert a != c
    assert "seed 7" in a.name
    assert a.geometry == rig.geometry  # the kinematics stay nominal
    kin.check_workspace_inside_strokes(a)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_draw_respects_ranges(rig, seed):
    true = apply_mismatch(rig, MISMATCH, seed)
    m = MISMATCH
    for nom, tru in zip(rig.cylinders, true.cylinders, strict=True):
        assert inside(rel(tru.reduced_mass_kg, nom.reduced_mass_kg), m.mass)
        f_c = rel(tru.coulomb_force_n, nom.coulomb_force_n)
        assert inside(f_c, m.friction)
        assert rel(tru.static_force_n, nom.static_force_n) == pytest.approx(f_c)
        assert tru.static_force_n >= tru.coulomb_force_n
        for name in ("lugre_sigma0_n_m", "lugre_sigma1_n_s_m", "lugre_sigma2_n_s_m",
                     "stribeck_velocity_m_s"):
            assert inside(rel(getattr(tru, name), getattr(nom, name)), m.friction)
        for name in ("dead_volume_a_m3", "dead_volume_b_m3"):
            assert inside(rel(getattr(tru, name), getattr(nom, name)), m.dead_volume)
        assert (tru.bore_m, tru.rod_m, tru.stroke_m) == (nom.bore_m, nom.rod_m, nom.stroke_m)
    for nom, tru in zip(rig.valves, true.valves, strict=True):
        assert inside(rel(tru.sonic_conductance_max_m3_s_pa, nom.sonic_conductance_max_m3_s_pa),
                      m.conductance)
    p_nom, p_true = rig.pneumatics, true.pneumatics
    assert inside(rel(p_true.supply_pressure_pa - p_true.ambient_pressure_pa,
                      p_nom.supply_pressure_pa - p_nom.ambient_pressure_pa), m.supply_pressure)
    assert inside(rel(true.load.payload_mass_kg, rig.load.payload_mass_kg), m.mass)
    assert inside(rel(true.sensors.position_noise_m, rig.sensors.position_noise_m),
                  m.sensor_noise)


def test_valves_get_their_own_spread(rig):
    true = apply_mismatch(rig, ParameterMismatch(), seed=1)
    conductances = {v.sonic_conductance_max_m3_s_pa for v in true.valves}
    assert len(conductances) == 6


def test_no_mismatch_is_the_nominal_rig(rig):
    true = apply_mismatch(rig, ParameterMismatch.none(), seed=3)
    assert replace(true, name=rig.name) == rig


def test_a_zero_range_does_not_reshuffle_the_others(rig):
    with_noise = apply_mismatch(rig, replace(MISMATCH, supply_pressure=(0.0, 0.1)), seed=5)
    without = apply_mismatch(rig, replace(MISMATCH, supply_pressure=(0.0, 0.0)), seed=5)
    assert with_noise.cylinders == without.cylinders
    assert with_noise.valves == without.valves
    assert with_noise.sensors == without.sensors


@pytest.mark.parametrize("bounds", [(0.3, 0.1), (-0.1, 0.2), (0.0, 0.95)])
def test_invalid_range_names_the_field(bounds):
    with pytest.raises(RigParameterError) as err:
        ParameterMismatch(friction=bounds)
    assert err.value.source == "mismatch.friction"
