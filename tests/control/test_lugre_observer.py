"""LuGre friction observer: discretisation, stability, convergence on an independent plant."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tumourmimic.control import _kernels as k
from tumourmimic.control.cascaded import pack_cascaded_params
from tumourmimic.control.observer import (
    lugre_error_dynamics,
    lugre_observer_gain,
    lugre_observer_reference,
    observer_gain,
    observer_update,
)
from tumourmimic.control.parameters import load_controller_params, parse_controller_toml
from tumourmimic.errors import ControllerParameterError

MASS, DT, F_OBS = 0.25, 1e-3, 145.0
S0, S1, S2, FC, FS, VS = 1e5, 300.0, 30.0, 3.0, 5.0, 5e-3


def _params(s0=S0, s1=S1, s2=S2, fc=FC, fs=FS, vs=VS) -> np.ndarray:
    p = np.zeros(k.NPARAM)
    o = k.CP_CYL
    p[o + k.CC_LG_ON] = 1.0
    p[o + k.CC_LG_SIGMA0] = s0
    p[o + k.CC_LG_SIGMA1] = s1
    p[o + k.CC_LG_SIGMA2] = s2
    p[o + k.CC_LG_FC] = fc
    p[o + k.CC_LG_FSC] = fs - fc
    p[o + k.CC_INV_VS2] = 1.0 / vs**2
    return p


@pytest.mark.parametrize("v", [0.0, 1e-5, 3e-4, 2e-3, 5e-3, -8e-3, 2e-2, -4e-2])
def test_kernel_step_matches_the_expm_reference(v):
    """The closed-form 2x2 exponential equals scipy's expm of the augmented system.

    Speeds up to 40 mm/s cover the stiff range (a T up to ~1.3, (sigma1 + sigma2) T / m =
    1.3); the bristle deflection and the innovation are nonzero.
    """
    p = _params()
    gain = lugre_observer_gain(MASS, DT, F_OBS, S0, S1, S2)
    est = np.array([0.012, v, 1.3])
    z = 2.1e-5 * (1 if v >= 0 else -1)
    state = np.zeros(8)
    state[:3] = est
    state[6] = z
    fric = k.lugre_observer_update(state, 0, 6, 0.012 + v * DT + 3e-6, 2.4, DT, 1.0 / MASS,
                                   *gain, p, k.CP_CYL)
    ref, z_ref, fric_ref = lugre_observer_reference(est, z, 0.012 + v * DT + 3e-6, 2.4, MASS,
                                                    DT, gain, S0, S1, S2, FC, FS, VS)
    for got, want, atol in zip(state[:3], ref, (1e-15, 1e-12, 1e-9), strict=True):
        assert got == pytest.approx(want, rel=1e-9, abs=atol)
    assert state[6] == pytest.approx(z_ref, rel=1e-9, abs=1e-15)
    assert fric == pytest.approx(fric_ref, rel=1e-9, abs=1e-9)


def test_bristle_step_is_the_exact_solution():
    """z(h) of z' = v - a z at a held velocity against solve_ivp (a h = 6: stiff)."""
    p = _params()
    v, z0, h = 0.018, -1e-5, 1e-2
    a = k.lugre_rate(v, p, k.CP_CYL)
    assert a * h > 5.0
    sol = solve_ivp(lambda t, z: v - a * z, (0.0, h), [z0], method="Radau", rtol=1e-11,
                    atol=1e-16)
    assert k.lugre_bristle_step(z0, v, h, p, k.CP_CYL) == pytest.approx(sol.y[0, -1], rel=1e-8)


@pytest.mark.parametrize("design", ["presliding", "mass"])
def test_error_dynamics_stable_at_every_speed(design):
    """Spectral radius < 1 for 0.1-40 mm/s; pre-sliding design: triple pole at a = 0."""
    if design == "presliding":
        gain = lugre_observer_gain(MASS, DT, F_OBS, S0, S1, S2)
    else:
        gain = observer_gain(MASS, DT, F_OBS)
    for v in np.concatenate([np.geomspace(1e-4, 4e-2, 25), -np.geomspace(1e-4, 4e-2, 7)]):
        rho = np.max(np.abs(np.linalg.eigvals(
            lugre_error_dynamics(MASS, DT, gain, v, S0, S1, S2, FC, FS, VS))))
        assert rho < 1.0 - 1e-4
    if design == "presliding":
        ev = np.linalg.eigvals(lugre_error_dynamics(MASS, DT, gain, 0.0, S0, S1, S2, FC, FS,
                                                    VS))
        ev = ev[np.argsort(np.abs(ev - 1.0))]
        # one eigenvalue 1 (sigma0 z and a constant F_U are not separable at rest), the
        # observable three at the designed z_o (a triple root: spread ~ eps^(1/3))
        assert abs(ev[0] - 1.0) < 1e-9
        z_o = math.exp(-2 * math.pi * F_OBS * DT)
        np.testing.assert_allclose(np.abs(ev[1:]), z_o, atol=2e-4)


def _lugre_loop(true: dict, load: float, n: int) -> tuple[np.ndarray, ...]:
    """Nonlinear LuGre plant integrated independently (scipy Radau, sample by sample).

    The force, held over each sample, makes the mass follow x_d = 2 mm sin(2 pi t) (speeds
    up to 12.6 mm/s, reversals with stick-slip as on the rig): feed-forward
    ``load + m x_d'' + F_C tanh(x_d'/1 mm/s) + sigma_2 x_d'`` plus a PD (20 Hz) on the TRUE
    state. Returns (positions, friction, forces), the first two at the sample instants.
    """
    s0, s1, s2 = true["s0"], true["s1"], true["s2"]
    fc, fs, vs, m = true["fc"], true["fs"], true["vs"], true["m"]

    def fric_of(v: float, z: float) -> tuple[float, float]:
        g = fc + (fs - fc) * math.exp(-(v / vs) ** 2)
        zdot = v - s0 * abs(v) * z / g
        return s0 * z + s1 * zdot + s2 * v, zdot

    def rhs(_t, y, f):
        _x, v, z = y
        fric, zdot = fric_of(v, z)
        return [v, (f - fric - load) / m, zdot]

    w = 2 * math.pi
    kp, kd = m * (2 * math.pi * 20) ** 2, 2 * m * 2 * math.pi * 20
    y = np.zeros(3)
    xs, fr, force = np.zeros(n), np.zeros(n), np.zeros(n)
    for i in range(n):
        t = i * DT
        x_d, v_d, a_d = 2e-3 * math.sin(w * t), 2e-3 * w * math.cos(w * t), \
            -2e-3 * w * w * math.sin(w * t)
        xs[i] = y[0]
        fr[i] = fric_of(y[1], y[2])[0]
        force[i] = (load + m * a_d + fc * math.tanh(v_d / 1e-3) + s2 * v_d
                    + kp * (x_d - y[0]) + kd * (v_d - y[1]))
        sol = solve_ivp(rhs, (0.0, DT), y, method="Radau", rtol=1e-8,
                        atol=[1e-12, 1e-10, 1e-13], args=(force[i],))
        y = sol.y[:, -1]
    return xs, fr, force


@pytest.mark.parametrize("scale", [1.0, 0.8])
def test_friction_estimate_converges_and_load_has_no_offset(scale):
    """Mass with LuGre friction and a 2 N load following 2 mm sin(2 pi t) (``_lugre_loop``).

    The observer sees the position quantised to 1 um and the held force. With the
    observer's model = the true friction (scale 1): over the last 1.5 s (after 1 s) its
    friction estimate follows the true friction within 0.1 N RMS (measured 0.06; 0.13
    with the bristle rate frozen at the start of the sample instead of the mean
    velocity), F_U averages to the load within 0.05 N (no offset), and F_fric + F_U is
    closer to friction + load than the lumped observer's F_U of the same bandwidth
    (measured 0.09 vs 0.145 N). With the true friction 25 % larger than the model
    (scale 0.8) F_U carries the difference and the sum still beats the lumped observer.
    """
    n = 2500
    load = 2.0
    true = {"s0": S0, "s1": S1, "s2": S2, "fc": FC, "fs": FS, "vs": VS, "m": MASS}
    xs, fric_true, force = _lugre_loop(true, load, n)
    p = _params(S0 * scale, S1 * scale, S2 * scale, FC * scale, FS * scale)
    gain = lugre_observer_gain(MASS, DT, F_OBS, S0 * scale, S1 * scale, S2 * scale)
    lumped_gain = observer_gain(MASS, DT, F_OBS)
    st = np.zeros(8)
    lump = np.zeros(3)
    f_hat, f_u, tot_lump = (np.zeros(n) for _ in range(3))
    for i in range(1, n):
        y = round(xs[i] / 1e-6) * 1e-6
        f_hat[i] = k.lugre_observer_update(st, 0, 6, y, force[i - 1], DT, 1.0 / MASS, *gain,
                                           p, k.CP_CYL)
        f_u[i] = st[2]
        observer_update(lump, 0, y, force[i - 1], DT, 1.0 / MASS, *lumped_gain)
        tot_lump[i] = lump[2]
    late = slice(1000, n)
    assert np.ptp(xs[late]) > 3e-3                      # it moves most of the 4 mm p-p
    truth = fric_true[late] + load
    rms = float(np.sqrt(np.mean((f_hat[late] + f_u[late] - truth) ** 2)))
    rms_lumped = float(np.sqrt(np.mean((tot_lump[late] - truth) ** 2)))
    if scale == 1.0:
        assert np.sqrt(np.mean((f_hat[late] - fric_true[late]) ** 2)) < 0.1
        assert abs(np.mean(f_u[late]) - load) < 0.05
        assert rms < 0.75 * rms_lumped
    else:
        assert rms < rms_lumped


def test_settings_and_packing_use_the_nominal_model(nominal):
    """Only the listed cylinders carry the model, with kappa times the NOMINAL values."""
    base = load_controller_params()
    params = base.with_cascaded(friction_observer="lugre", friction_model_scale=0.5,
                                friction_cylinders=(0, 1))
    p = pack_cascaded_params(nominal, params)
    for i, cyl in enumerate(nominal.cylinders):
        o = k.CP_CYL + k.N_CC * i
        on = i < 2
        assert p[o + k.CC_LG_ON] == (1.0 if on else 0.0)
        if on:
            assert p[o + k.CC_LG_SIGMA0] == pytest.approx(0.5 * cyl.lugre_sigma0_n_m)
            assert p[o + k.CC_LG_FSC] == pytest.approx(
                0.5 * (cyl.static_force_n - cyl.coulomb_force_n))
            np.testing.assert_allclose(
                [p[o + k.CC_LX], p[o + k.CC_LV], p[o + k.CC_LF]],
                lugre_observer_gain(cyl.reduced_mass_kg, params.rates.dt_s,
                                    params.cascaded.observer_bandwidth_hz,
                                    0.5 * cyl.lugre_sigma0_n_m, 0.5 * cyl.lugre_sigma1_n_s_m,
                                    0.5 * cyl.lugre_sigma2_n_s_m))


def _toml_with(extra: str) -> str:
    from importlib import resources
    text = resources.files("tumourmimic").joinpath("data", "controller.toml").read_text()
    lines = [ln for ln in text.splitlines()
             if not ln.startswith(("friction_observer", "friction_model_scale",
                                   "friction_cylinders", "encoder_observer"))]
    i = lines.index("[pid]")
    return "\n".join(lines[:i] + extra.splitlines() + lines[i:]) + "\n"


def test_friction_observer_keys_are_checked():
    ok = parse_controller_toml(_toml_with('friction_observer = "lugre"\n'
                                          "friction_cylinders = [2, 1]\n"))
    assert ok.cascaded.friction_observer == "lugre"
    assert ok.cascaded.friction_cylinders == (0, 1)
    with pytest.raises(ControllerParameterError, match="friction_observer"):
        parse_controller_toml(_toml_with('friction_observer = "coulomb"\n'), "f.toml")
    with pytest.raises(ControllerParameterError, match="friction_cylinders"):
        parse_controller_toml(_toml_with("friction_cylinders = [0, 1]\n"), "f.toml")
    with pytest.raises(ControllerParameterError, match="friction_observer"):
        parse_controller_toml(_toml_with('friction_observer = "lugre"\n')
                              + '[experimental]\nencoder_observer = "cell"\n', "f.toml")
