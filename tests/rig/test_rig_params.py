"""Rig parameter file: the default loads in SI units, every invalid value names its key."""

from __future__ import annotations

import math

import pytest

from tumourmimic.errors import RigParameterError
from tumourmimic.rig import load_rig, parse_rig_toml, read_rig_file


def test_default_rig_loads_in_si(rig):
    assert rig.source == "<default rig>"
    cyl = rig.cylinders[0]
    assert cyl.bore_m == pytest.approx(16e-3)
    assert cyl.area_a_m2 == pytest.approx(math.pi * 0.016**2 / 4)
    assert cyl.area_b_m2 == pytest.approx(math.pi * (0.016**2 - 0.006**2) / 4)
    assert cyl.stroke_m == pytest.approx(50e-3)
    assert cyl.dead_volume_a_m3 == pytest.approx(3e-6)
    assert [c.reduced_mass_kg for c in rig.cylinders] == [0.25, 0.25, 0.20]
    assert cyl.stribeck_velocity_m_s == pytest.approx(5e-3)
    assert rig.pneumatics.supply_pressure_pa == pytest.approx(3.0e5)
    assert len(rig.valves) == 6
    assert rig.valve(1, "B") is rig.valves[3]
    assert rig.valves[0].spool_time_constant_s == pytest.approx(3e-3)
    assert rig.geometry.rod_length_home_m == pytest.approx(0.12)
    assert rig.workspace.lower_m == pytest.approx((-10e-3, -10e-3, -20e-3))
    assert rig.sensors.pressure_noise_pa == pytest.approx(200.0)


def test_load_rig_from_a_file_equals_default(rig_file, rig):
    from dataclasses import replace

    loaded = load_rig(rig_file())
    assert replace(loaded, source=rig.source) == rig


@pytest.mark.parametrize(
    ("changes", "key"),
    [
        ({"bore_mm": "-16.0"}, "cylinders.bore_mm"),
        ({"bore_mm": "[16.0, 0.0, 16.0]"}, "cylinders.bore_mm[1]"),
        ({"dead_volume_a_cm3": "-3.0"}, "cylinders.dead_volume_a_cm3"),
        ({"rod_mm": "16.0"}, "cylinders.rod_mm[0]"),
        ({"rod_mm": "[6.0, 6.0, 20.0]"}, "cylinders.rod_mm[2]"),
        ({"supply_pressure_gauge_bar": "-0.5"}, "pneumatics.supply_pressure_gauge_bar"),
        ({"supply_pressure_gauge_bar": "0.0"}, "pneumatics.supply_pressure_gauge_bar"),
        ({"reduced_mass_kg": "[0.25, 0.25]"}, "cylinders.reduced_mass_kg"),
        ({"dead_zone": "[0.05, 0.05, 0.05]"}, "valves.dead_zone"),
        ({"home_cylinder_position_mm": "[25.0, 25.0]"}, "geometry.home_cylinder_position_mm"),
        ({"lever_arm_mm": None}, "geometry.lever_arm_mm"),
        ({"gas_constant_j_kg_k": None}, "pneumatics.gas_constant_j_kg_k"),
        ({"static_force_n": "2.0"}, "cylinders.static_force_n[0]"),
        ({"gravity_direction": "[0.0, -0.5, 0.0]"}, "load.gravity_direction"),
        ({"gravity_direction": "[0.0, -2.0, 0.0]"}, "load.gravity_direction[1]"),
        ({"cc_mm": "[5.0, 20.0]"}, "workspace.cc_mm"),
        ({"encoder_counts_per_rev": "400.5"}, "sensors.encoder_counts_per_rev"),
        ({"stroke_mm": '"fifty"'}, "cylinders.stroke_mm"),
        ({"home_cylinder_position_mm": "[25.0, 25.0, 60.0]"},
         "geometry.home_cylinder_position_mm[2]"),
    ],
)
def test_invalid_value_names_the_key(rig_file, changes, key):
    path = rig_file(**changes)
    with pytest.raises(RigParameterError) as err:
        load_rig(path)
    assert err.value.source == f"{path}: {key}"
    # the key's line where the file has the key; a missing key has none
    line = "" if err.value.line is None else f", line {err.value.line}"
    assert str(err.value).startswith(f"{path}: {key}{line}: ")
    if err.value.line is not None:
        text_line = path.read_text().splitlines()[err.value.line - 1]
        assert text_line.startswith(key.split(".")[1].split("[")[0] + " =")


def test_unknown_key_names_the_key(rig_file):
    path = rig_file(extra="\nstroke_margin_inch = 0.1\n")  # lands in [workspace]
    with pytest.raises(RigParameterError, match="stroke_margin_inch") as err:
        load_rig(path)
    assert err.value.source == f"{path}: workspace.stroke_margin_inch"


def test_unknown_top_level_key(default_text):
    with pytest.raises(RigParameterError) as err:
        parse_rig_toml('colour = "red"\n' + default_text, "x.toml")
    assert err.value.source == "x.toml: colour"


def test_missing_table_and_bad_toml(default_text):
    start, end = default_text.index("[load]"), default_text.index("[sensors]")
    with pytest.raises(RigParameterError, match="missing table") as err:
        parse_rig_toml(default_text[:start] + default_text[end:], "x.toml")
    assert err.value.source == "x.toml: [load]"
    with pytest.raises(RigParameterError, match="unknown key") as err:
        parse_rig_toml(default_text.replace("[load]", "[loads]"), "x.toml")
    assert err.value.source == "x.toml: loads"
    with pytest.raises(RigParameterError, match="not valid TOML"):
        parse_rig_toml("name = ", "x.toml")


def test_missing_file(tmp_path):
    with pytest.raises(RigParameterError, match="file not found"):
        read_rig_file(tmp_path / "nope.toml")
