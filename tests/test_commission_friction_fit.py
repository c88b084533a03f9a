"""The steady-sweep friction fit: F = sgn(v) F_C + sigma_2 v + m_p g(x), on windows whose
answer is known, and the rig files calibration writes are ones the rig parser accepts."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tumourmimic.commission import calibrate as cal_mod
from tumourmimic.commission.calibrate import fit_friction_static, viscous_identifiable
from tumourmimic.commission.experiments import CommissioningError
from tumourmimic.rig import load_rig


@pytest.fixture(scope="module")
def nominal():
    return load_rig()


def _windows(nominal, speeds_m_s, fc, s2, payload_kg, rng):
    """Steady windows (rows v, F, x1, x2, x3) of every cylinder, exact forces."""
    points = {}
    for i, cyl in enumerate(nominal.cylinders):
        n = 6 * len(speeds_m_s)
        x = np.tile(0.5 * np.array([c.stroke_m for c in nominal.cylinders]), (n, 1))
        x[:, i] = rng.uniform(0.2, 0.8, n) * cyl.stroke_m  # the payload's load moves
        v = np.repeat(speeds_m_s, 6) * rng.choice((-1.0, 1.0), n)
        g = cal_mod._load_per_kg(x, nominal)[:, i]
        f = np.sign(v) * fc[i] + s2[i] * v + payload_kg * g
        points[i] = np.column_stack((v, f, x))
    return points


def test_two_speeds_give_back_the_coulomb_and_viscous_friction(nominal):
    rng = np.random.default_rng(1)
    fc, s2 = (2.6, 3.4, 1.9), (22.0, 41.0, 15.0)
    points = _windows(nominal, (0.012, 0.030), fc, s2, 0.08, rng)
    statics, payload, _, rms, fitted = fit_friction_static(points, nominal)
    for i in range(3):
        assert statics[i] == pytest.approx((fc[i], s2[i]), rel=1e-6)
        assert f"cylinder_{i + 1}.lugre_sigma2_n_s_m" in fitted
    assert payload == pytest.approx(0.08, rel=1e-6) and rms < 1e-9


def test_one_speed_keeps_the_nominal_viscous_friction(nominal):
    # at one speed sgn(v) F_C + sigma_2 v is one number: sigma_2 stays nominal and F_C
    # takes the rest (an unconstrained fit gave sigma_2 = -17.8 N s/m on such a record)
    rng = np.random.default_rng(2)
    fc, s2 = (4.45, 3.0, 2.0), (17.7, 30.0, 30.0)
    points = _windows(nominal, (0.0262,), fc, s2, 0.0, rng)
    points[1] = _windows(nominal, (0.010, 0.025), fc, s2, 0.0, rng)[1]
    assert not viscous_identifiable(points[0]) and viscous_identifiable(points[1])
    statics, _, _, _, fitted = fit_friction_static(points, nominal)
    s2_nom = nominal.cylinders[0].lugre_sigma2_n_s_m
    assert "cylinder_1.lugre_sigma2_n_s_m" not in fitted
    assert statics[0][1] == s2_nom
    assert statics[0][0] == pytest.approx(fc[0] + (s2[0] - s2_nom) * 0.0262, rel=1e-4)
    assert statics[1] == pytest.approx((fc[1], s2[1]), rel=1e-6)


def test_no_negative_friction_or_payload_reaches_the_rig(nominal):
    # forces that fall with speed (noise, a Stribeck tail) pull sigma_2 below 0
    rng = np.random.default_rng(3)
    points = _windows(nominal, (0.010, 0.030), (3.0, 3.0, 3.0), (-20.0, 25.0, 25.0), 0.0,
                      rng)
    statics, payload, _, _, fitted = fit_friction_static(points, nominal)
    assert all(fc >= 0.0 and s2 >= 0.0 for fc, s2 in statics.values()) and payload >= 0.0
    assert fitted["cylinder_1.lugre_sigma2_n_s_m"].value == pytest.approx(0.0, abs=1e-9)


def test_calibrate_refuses_to_write_a_rig_the_parser_refuses(tmp_path, nominal,
                                                               monkeypatch):
    from tumourmimic.commission import session
    from tumourmimic.commission.calibrate import Calibration

    commission = tmp_path / "c"
    commission.mkdir()
    session.commission_on_twin(commission, nominal, seed=0,
                               settings=session.CommissionSettings(experiments=("blocked",)))
    bad = replace(nominal, cylinders=(replace(nominal.cylinders[0], lugre_sigma2_n_s_m=-1.0),
                                      *nominal.cylinders[1:]))
    monkeypatch.setattr(session, "calibrate", lambda *a, **k: Calibration(
        bad, {}, {}, np.zeros(3), np.ones(3)))
    out = tmp_path / "out" / "rig.toml"
    out.parent.mkdir()
    with pytest.raises(CommissioningError, match=r"lugre_sigma2_n_s_m.*nothing written"):
        session.calibrate_dir(commission, out)
    assert list(out.parent.iterdir()) == []


def test_one_speed_with_a_measured_viscous_friction_gives_back_the_coulomb_force(nominal):
    # sigma_2 measured elsewhere (the modulated slides' damping): F_C is exact again
    rng = np.random.default_rng(3)
    fc, s2 = (4.45, 3.0, 2.0), (17.7, 30.0, 22.0)
    points = _windows(nominal, (0.0262,), fc, s2, 0.05, rng)
    points[1] = _windows(nominal, (0.010, 0.025), fc, s2, 0.05, rng)[1]
    points[2] = _windows(nominal, (0.010, 0.025), fc, s2, 0.05, rng)[2]
    statics, payload, _, _, fitted = fit_friction_static(points, nominal, {0: 17.7, 1: 99.0})
    assert statics[0] == pytest.approx((fc[0], 17.7), rel=1e-6)
    assert "cylinder_1.lugre_sigma2_n_s_m" not in fitted  # the caller says where it came from
    # a cylinder with two speeds fits its own sigma_2 whatever it is told
    assert statics[1] == pytest.approx((fc[1], s2[1]), rel=1e-6)
    assert payload == pytest.approx(0.05, rel=1e-6)
