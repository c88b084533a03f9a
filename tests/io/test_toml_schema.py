"""The settings schema: every number has a physical range, a value outside is refused with
it (file, key, line), and the default of an optional key lies inside its range."""

from __future__ import annotations

import subprocess
import sys
from importlib import resources

import pytest

from tumourmimic.control import parameters as cp
from tumourmimic.errors import ControllerParameterError, RigParameterError
from tumourmimic.io.toml_schema import REQUIRED, Range, keys_of
from tumourmimic.rig import params as rp

SCHEMAS = [rp.Geometry, rp.CylinderParams, rp.ValveParams, rp.PneumaticParams, rp.LoadParams,
           rp.SensorParams, rp.WorkspaceParams, cp.RateParams, cp.CascadedParams,
           cp.PIDParams]


def _rig_text() -> str:
    return resources.files("tumourmimic").joinpath("data", "default_rig.toml").read_text()


@pytest.mark.parametrize("cls", SCHEMAS, ids=lambda c: c.__name__)
def test_every_number_has_a_physical_range_and_a_default_inside(cls):
    keys = keys_of(cls, every=True)
    assert keys
    for name, key in keys.items():
        if key.kind in (float, int) and not key.cylinders:
            assert isinstance(key.range, Range), name
            assert key.range.low < key.range.high, name
        if key.default is not REQUIRED and key.kind is float:
            values = key.default if isinstance(key.default, list) else [key.default]
            assert all(v in key.range for v in values), name
        if key.kind is str:
            assert key.default is REQUIRED or key.default in key.choices


def test_range_text():
    assert str(Range(0, 10, low_open=True)) == "(0, 10]"
    assert 0 not in Range(0, 10, low_open=True) and 10 in Range(0, 10, low_open=True)
    assert 10 not in Range(0, 10, high_open=True)


def test_huge_supply_pressure_is_refused_with_its_range(tmp_path):
    """A supply of 1e9 bar gauge is refused with exit 2 and one line naming its range (a
    value the physics cannot hold must not run into NaN)."""
    text = _rig_text().replace("supply_pressure_gauge_bar = 2.0",
                               "supply_pressure_gauge_bar = 1e9")
    rig = tmp_path / "rig.toml"
    rig.write_text(text)
    line = text.splitlines().index("supply_pressure_gauge_bar = 1e9") + 1
    out = subprocess.run([sys.executable, "-m", "tumourmimic", "run", "--trials", "1",
                          "--rig", str(rig), "--json"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2
    assert out.stdout == ""
    assert out.stderr == (f"tumourmimic: error: {rig}: pneumatics.supply_pressure_gauge_bar, "
                          f"line {line}: must lie in (0, 10] bar gauge, got 1e+09\n")


@pytest.mark.parametrize(("key", "value", "words"), [
    ("reduced_mass_kg", "1e6", "must lie in (0, 100] kg, got 1e+06"),
    ("bore_mm", "0.0", "must lie in (0, 320] mm, got 0"),
    ("sonic_conductance_max_m3_s_pa", "1.0", "must lie in (0, 1e-06] m^3/(s Pa), got 1"),
    ("spool_time_constant_ms", "-1", "must lie in (0, 1000] ms, got -1"),
    ("ambient_pressure_pa", "1.0", "must lie in [50000, 110000] Pa, got 1"),
    ("encoder_counts_per_rev", "0", "must lie in [1, 1e+08], got 0"),
    ("max_velocity_mm_s", "[60.0, 60.0, 1e9]", "must lie in (0, 10000] mm/s, got 1e+09"),
])
def test_rig_values_outside_their_range_are_refused(key, value, words):
    text = _rig_text()
    lines = [ln for ln in text.splitlines() if ln.startswith(f"{key} =")]
    assert len(lines) == 1
    with pytest.raises(RigParameterError) as err:
        rp.parse_rig_toml(text.replace(lines[0], f"{key} = {value}"), "r.toml")
    assert words in str(err.value)
    assert err.value.line == text.splitlines().index(lines[0]) + 1


def _controller_text() -> str:
    return resources.files("tumourmimic").joinpath("data", "controller.toml").read_text()


def test_experimental_table_is_read_and_checked():
    text = _controller_text() + "\n[experimental]\nfriction_prediction_ms = 1.5\n"
    p = cp.parse_controller_toml(text, "c.toml")
    assert p.cascaded.friction_prediction_s == pytest.approx(1.5e-3)
    with pytest.raises(ControllerParameterError) as err:
        cp.parse_controller_toml(text.replace("= 1.5", "= 50"), "c.toml")
    assert err.value.source == "c.toml: experimental.friction_prediction_ms"
    assert "must lie in [0, 20] ms, got 50" in str(err.value)
    with pytest.raises(ControllerParameterError, match="unknown key"):
        cp.parse_controller_toml(text + "colour = 1\n", "c.toml")


def test_shipped_profiles_use_no_experimental_setting():
    for profile in cp.PROFILES:
        p = cp.load_controller_params(profile=profile).cascaded
        for name, key in keys_of(cp.CascadedParams, cp.EXPERIMENTAL).items():
            value = getattr(p, name)
            assert value == (key.default * key.scale if key.kind is float else key.default)


def test_changed_settings_are_checked_against_the_ranges_and_name_the_field():
    p = cp.load_controller_params()
    with pytest.raises(ControllerParameterError) as err:
        p.with_cascaded(outer_damping=9.0)
    assert err.value.parameter == "outer_damping"
    assert "cascaded.outer_damping" in err.value.source and "(0, 5]" in str(err.value)
    with pytest.raises(ControllerParameterError) as err:
        p.with_cascaded(outer_bandwidth_hz=200.0)
    assert err.value.parameter == "outer_bandwidth_hz"
