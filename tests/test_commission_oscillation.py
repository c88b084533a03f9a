"""The mass from a modulated slide: the frequency-response reading and the experiment."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tumourmimic.commission.calibrate import (
    calibrate,
    fit_mass_oscillation,
    oscillation_response,
)
from tumourmimic.commission.experiments import (
    CommissionSettings,
    Record,
    run_commissioning,
    vent_for_speed,
)
from tumourmimic.rig import load_rig
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch


@pytest.fixture(scope="module")
def nominal():
    return load_rig()


def _record(nominal, x: np.ndarray, force: np.ndarray, freqs: list[float]) -> Record:
    """A cylinder-3 oscillation record whose readings are ``x`` and the force ``force``
    (chamber B at ambient: F = A_A (p_A - p_0))."""
    n = x.shape[0]
    c = nominal.cylinders[2]
    p0 = nominal.pneumatics.ambient_pressure_pa
    sensors = np.zeros((n, 9))
    sensors[:, 2] = x
    sensors[:, 3:] = p0
    sensors[:, 7] = p0 + force / c.area_a_m2
    return Record("oscillation_c3_p", "oscillation", np.zeros((n - 1, 6)), sensors,
                  {"cylinder": 2, "direction": 1, "freqs_hz": freqs,
                   "modulation_sample": 0})


def _slide(m: float, c: float, v0: float, amps_m: list[float], freqs: list[float],
           n: int = 1200, dt: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Analytic sliding motion ``x = x_0 + v_0 t + sum X_j sin(w_j t)`` and the force that
    drives it on the sliding branch, ``F = F_C + c x' + m x''``."""
    t = np.arange(n) * dt
    x = 0.01 + v0 * t
    v = np.full(n, v0)
    a = np.zeros(n)
    for amp, f in zip(amps_m, freqs, strict=True):
        w = 2 * math.pi * f
        x = x + amp * np.sin(w * t)
        v = v + amp * w * np.cos(w * t)
        a = a - amp * w**2 * np.sin(w * t)
    return x, 3.0 + c * v + m * a


def test_response_of_an_analytic_slide_gives_mass_and_damping(nominal):
    """H = -m w^2 + i w c exactly, for a motion that satisfies m x'' + c x' + F_C = F."""
    freqs = [20.0, 47.0]
    x, f = _slide(0.23, 31.0, 0.035, [80e-6, 15e-6], freqs)
    rec = _record(nominal, x, f, freqs)
    resp = oscillation_response(rec, nominal, np.zeros(3), 0.0, 1e-3, settle_s=0.0)
    assert [round(om / (2 * math.pi)) for om, _, _ in resp] == [20, 47]
    for om, _, h in resp:
        assert -h.real / om**2 == pytest.approx(0.23, rel=1e-6)
        assert h.imag / om == pytest.approx(31.0, rel=1e-6)
    assert abs(resp[0][1]) == pytest.approx(80e-6, rel=1e-6)
    masses, fitted, _ = fit_mass_oscillation([rec], nominal, np.zeros(3), 0.0, 1e-3)
    assert masses[2] == pytest.approx(0.23, rel=1e-4)
    assert fitted["cylinder_3.oscillation_damping_n_s_m"].value == pytest.approx(31.0, rel=1e-4)


def test_a_slide_that_stops_gives_no_mass(nominal):
    """A swing larger than the slide: the speed crosses zero (stiction), no reading."""
    freqs = [20.0, 47.0]
    x, f = _slide(0.23, 31.0, 0.005, [80e-6, 15e-6], freqs)
    rec = _record(nominal, x, f, freqs)
    assert oscillation_response(rec, nominal, np.zeros(3), 0.0, 1e-3) == []
    assert fit_mass_oscillation([rec], nominal, np.zeros(3), 0.0, 1e-3)[0] == {}


def test_a_slide_that_sticks_late_or_trips_is_read_up_to_there(nominal):
    """The piston slides for 0.8 s, then stops (stick) and the record ends at a speed
    trip: the reading uses the whole 20 Hz periods before the speed first falls below
    4 mm/s, exactly, and a tripped record counts like any other."""
    freqs = [20.0, 47.0]
    x, f = _slide(0.23, 31.0, 0.035, [80e-6, 15e-6], freqs)
    x[800:], f[800:] = x[800], 0.5  # stuck from 0.8 s, a force off the sliding branch
    rec = _record(nominal, x, f, freqs)
    rec.meta["tripped"] = "cylinder 3 moved at 83 mm/s, above the limit 80 mm/s"
    resp = oscillation_response(rec, nominal, np.zeros(3), 0.0, 1e-3, settle_s=0.0)
    assert len(resp) == 2
    for om, _, h in resp:
        assert -h.real / om**2 == pytest.approx(0.23, rel=1e-6)
        assert h.imag / om == pytest.approx(31.0, rel=1e-6)
    masses, _, _ = fit_mass_oscillation([rec], nominal, np.zeros(3), 0.0, 1e-3)
    assert masses[2] == pytest.approx(0.23, rel=1e-4)


def test_vent_for_speed_interpolates_and_extrapolates():
    pts = np.array([[0.08, 0.02], [0.06, 0.01], [0.10, 0.03]])
    assert vent_for_speed(pts, 0.025, 0.5) == pytest.approx(0.09)
    assert vent_for_speed(pts, 0.04, 0.5) == pytest.approx(0.12)
    assert vent_for_speed(pts[:1], 0.025, 0.16) == 0.16
    assert vent_for_speed(pts, 1.0, 0.16) == 0.3  # capped


def test_oscillation_on_a_twin_gives_the_mass_of_its_cylinder(nominal):
    """A twin at twice the mismatch (seed 3, not one of the eight evaluation twins),
    cylinder 1 (an encoder cylinder): sweeps, then the modulated slides. The slides
    never stop, the mass is within 10 % of the hidden truth and the damping the
    oscillation sees within 25 % of the true sigma_2 (the friction model is not used)."""
    from tumourmimic.commission.twin_plant import commission_twin

    true = apply_mismatch(nominal, ParameterMismatch().scaled(2.0), 3)
    plant, _ = commission_twin(true, seed=3)
    st = CommissionSettings(experiments=("supply", "zero", "sweep", "oscillation"),
                            cylinders=(0,))
    records = run_commissioning(plant, nominal, st)
    osc = [r for r in records if r.kind == "oscillation"]
    assert [r.name for r in osc] == ["oscillation_c1_p", "oscillation_c1_n"]
    cal = calibrate(records, nominal)
    m = cal.parameters["cylinder_1.reduced_mass_kg"]
    assert m.source == "oscillation"
    assert m.value == pytest.approx(true.cylinders[0].reduced_mass_kg, rel=0.10)
    # the nominal mass was far off: the fit moved it
    assert abs(nominal.cylinders[0].reduced_mass_kg / true.cylinders[0].reduced_mass_kg
               - 1) > 0.3
    c = cal.parameters["cylinder_1.oscillation_damping_n_s_m"].value
    assert c == pytest.approx(true.cylinders[0].lugre_sigma2_n_s_m, rel=0.25)
