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


def _per_cylinder_text() -> str:
    text = _default_text()
    for old, new in (("outer_bandwidth_hz = 30.0", "outer_bandwidth_hz = [30.0, 30.0, 22.0]"),
                     ("pressure_level_bar = 1.6", "pressure_level_bar = [1.6, 1.6, 1.8]"),
                     ("pressure_time_constant_ms = 5.0",
                      "pressure_time_constant_ms = [5.0, 5.0, 8.0]")):
        assert old in text
        text = text.replace(old, new, 1)
    return text


def test_per_cylinder_lists_parse_and_resolve():
    p = parse_controller_toml(_per_cylinder_text(), "c.toml").cascaded
    assert p.outer_bandwidth_hz == (30.0, 30.0, 22.0)
    assert p.for_cylinder(0).outer_bandwidth_hz == 30.0
    assert p.for_cylinder(2).outer_bandwidth_hz == 22.0
    assert p.for_cylinder(2).pressure_level_pa == pytest.approx(1.8e5)   # bar -> Pa
    assert p.for_cylinder(2).pressure_time_constant_s == pytest.approx(8.0e-3)  # ms -> s
    assert p.for_cylinder(1).integral_ratio == p.integral_ratio       # a scalar stays
    # three equal values are the scalar
    same = parse_controller_toml(_default_text().replace(
        "outer_damping = 1.13", "outer_damping = [1.13, 1.13, 1.13]", 1)).cascaded
    assert same.outer_damping == 1.13


@pytest.mark.parametrize(("old", "new", "key", "words"), [
    ("outer_bandwidth_hz = 30.0", "outer_bandwidth_hz = [41.0, 41.0, 200.0]",
     "cascaded.outer_bandwidth_hz", "cylinder 3"),
    ("outer_bandwidth_hz = 30.0", "outer_bandwidth_hz = [41.0, 41.0]",
     "cascaded.outer_bandwidth_hz", "one per cylinder"),
    ("spool_pole_ms = 2.23", "spool_pole_ms = [2.23, 5.2, 2.23]",
     "cascaded.spool_pole_ms", "cylinder 2"),
])
def test_bad_per_cylinder_values_name_key_and_cylinder(old, new, key, words):
    text = _default_text()
    assert old in text
    with pytest.raises(ControllerParameterError) as err:
        parse_controller_toml(text.replace(old, new, 1), "c.toml")
    assert key in err.value.source and words in str(err.value)


def test_per_cylinder_settings_reach_only_their_cylinder(nominal):
    from tumourmimic.control import _kernels as k
    from tumourmimic.control.cascaded import pack_cascaded_params

    base = pack_cascaded_params(nominal, load_controller_params())
    per = pack_cascaded_params(nominal, parse_controller_toml(_per_cylinder_text(), "c.toml"))
    cyl = [slice(k.CP_CYL + k.N_CC * i, k.CP_CYL + k.N_CC * (i + 1)) for i in range(3)]
    valves = [slice(k.CP_VALVE + k.N_CV * 2 * i, k.CP_VALVE + k.N_CV * 2 * (i + 1))
              for i in range(3)]
    for i in (0, 1):   # cylinders 1 and 2 keep the scalar settings exactly
        assert (per[cyl[i]] == base[cyl[i]]).all()
        assert (per[valves[i]] == base[valves[i]]).all()
    o = k.CP_CYL + 2 * k.N_CC
    # slower outer loop: k0 = w^2 scales with (22 / 30)^2
    assert per[o + k.CC_K0] == pytest.approx(base[o + k.CC_K0] * (22.0 / 30.0) ** 2)
    # level condition S = (A_A + A_B) p_level (absolute): higher with 1.8 bar gauge
    assert per[o + k.CC_LEVEL_SUM] > base[o + k.CC_LEVEL_SUM]
    # slower pressure loop: smaller pressure gain on both valves of cylinder 3
    assert (per[valves[2]][k.CV_KP::k.N_CV] < base[valves[2]][k.CV_KP::k.N_CV]).all()
    assert (per[: k.CP_KIN] == base[: k.CP_KIN]).all()


def test_per_cylinder_friction_observer_gains(nominal):
    from tumourmimic.control import _kernels as k
    from tumourmimic.control.cascaded import pack_cascaded_params
    from tumourmimic.control.observer import lugre_observer_gain, observer_gain

    text = _default_text()
    for old, new in (('friction_observer = "lugre"',
                      'friction_observer = "lugre"\n'
                      'friction_observer_gains = ["presliding", "presliding", "mass"]'),
                     ("friction_model_scale = 0.5", "friction_model_scale = [0.5, 0.5, 0.3]"),
                     ("friction_cylinders = [1, 2]", "friction_cylinders = [1, 2, 3]")):
        assert old in text
        text = text.replace(old, new, 1)
    params = parse_controller_toml(text, "c.toml")
    c = params.cascaded
    assert c.for_cylinder(2).friction_observer_gains == "mass"
    assert c.for_cylinder(0).friction_observer_gains == "presliding"
    p = pack_cascaded_params(nominal, params)
    dt, f = params.rates.dt_s, c.observer_bandwidth_hz
    for i, scale in ((0, 0.5), (2, 0.3)):
        cyl = nominal.cylinders[i]
        o = k.CP_CYL + k.N_CC * i
        gains = p[o + k.CC_LX], p[o + k.CC_LV], p[o + k.CC_LF]
        want = (observer_gain(cyl.reduced_mass_kg, dt, f) if i == 2 else
                lugre_observer_gain(cyl.reduced_mass_kg, dt, f, scale * cyl.lugre_sigma0_n_m,
                                    scale * cyl.lugre_sigma1_n_s_m,
                                    scale * cyl.lugre_sigma2_n_s_m))
        assert gains == pytest.approx(tuple(want), rel=1e-12)
        assert p[o + k.CC_LG_ON] == 1.0
        assert p[o + k.CC_LG_FC] == pytest.approx(scale * cyl.coulomb_force_n)
    # the presliding and mass gains differ, so the test above can tell them apart
    cyl = nominal.cylinders[2]
    assert (lugre_observer_gain(cyl.reduced_mass_kg, dt, f, 0.3 * cyl.lugre_sigma0_n_m,
                                0.3 * cyl.lugre_sigma1_n_s_m, 0.3 * cyl.lugre_sigma2_n_s_m)[2]
            != pytest.approx(observer_gain(cyl.reduced_mass_kg, dt, f)[2], rel=1e-3))
    with pytest.raises(ControllerParameterError) as err:
        parse_controller_toml(text.replace('"mass"]', '"massive"]'), "c.toml")
    assert "cascaded.friction_observer_gains" in err.value.source
