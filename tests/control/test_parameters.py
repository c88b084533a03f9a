"""Controller settings file: defaults, validation naming the key."""

from __future__ import annotations

import pytest

from tumourmimic.control.parameters import (
    ControllerParams,
    load_controller_params,
    parse_controller_toml,
)
from tumourmimic.errors import ControllerParameterError


def _default_text() -> str:
    from importlib import resources

    return resources.files("tumourmimic").joinpath("data", "controller.toml").read_text()


def test_defaults_load_in_si():
    p = load_controller_params()
    assert isinstance(p, ControllerParams)
    assert p.rates.control_rate_hz == 1000.0
    assert p.rates.outer_divider == 2
    assert 0.0 < p.cascaded.pressure_time_constant_s < 0.01   # ms -> s
    assert p.cascaded.pressure_level_pa > 1e4                 # bar -> Pa
    assert len(p.pid.kp_per_m) == 3


@pytest.mark.parametrize(("old", "new", "key"), [
    ("outer_bandwidth_hz = ", "outer_bandwidth_hz = -", "cascaded.outer_bandwidth_hz"),
    ("outer_rate_hz = 500.0", "outer_rate_hz = 300.0", "rates.outer_rate_hz"),
    ("observer_bandwidth_hz = ", "observer_bandwidth_hz = 9", "cascaded.observer_bandwidth_hz"),
    ("kp_per_mm = ", "kp_per_mm = [1.0, 2.0] #", "pid.kp_per_mm"),
    ("pressure_level_bar = ", "pressure_level_bar = 'x' #", "cascaded.pressure_level_bar"),
])
def test_bad_values_name_the_key(old, new, key):
    text = _default_text()
    assert old in text
    with pytest.raises(ControllerParameterError) as err:
        parse_controller_toml(text.replace(old, new, 1), "c.toml")
    assert err.value.source is not None and key in err.value.source


def test_unknown_and_missing_keys():
    text = _default_text()
    with pytest.raises(ControllerParameterError, match="unknown key"):
        parse_controller_toml(text.replace("\n[pid]\n", "\n[pid]\nkq_per_mm = 1.0\n"), "c.toml")
    with pytest.raises(ControllerParameterError) as err:
        parse_controller_toml(text.replace("outer_damping", "#outer_damping"), "c.toml")
    assert "cascaded.outer_damping" in err.value.source


def test_with_cascaded_validates():
    p = load_controller_params()
    assert p.with_cascaded(outer_bandwidth_hz=10.0).cascaded.outer_bandwidth_hz == 10.0
    with pytest.raises(ControllerParameterError):
        p.with_cascaded(outer_bandwidth_hz=200.0)


def test_missing_file(tmp_path):
    with pytest.raises(ControllerParameterError, match="file not found"):
        load_controller_params(tmp_path / "nope.toml")
