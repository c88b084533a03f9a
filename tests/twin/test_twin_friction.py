"""LuGre friction in the twin: pre-sliding, break-away between F_C and F_S, sliding."""

from __future__ import annotations

import numpy as np

from tumourmimic.twin import P_A, P_B, Twin, V, X


def _pressure_force(rig, s, i: int) -> float:
    c = rig.cylinders[i]
    return (c.area_a_m2 * s[i, P_A] - c.area_b_m2 * s[i, P_B]
            - rig.pneumatics.ambient_pressure_pa * (c.area_a_m2 - c.area_b_m2))


def test_break_away_force_lies_between_coulomb_and_static_force(rig_flat):
    # Ramp the pressure force slowly (valve 3A barely beyond its dead zone, about 10 N/s),
    # find the force at which the piston starts to slide (v > 0.5 mm/s).
    rig = rig_flat
    c = rig.cylinders[2]
    twin = Twin(rig, sensor_noise=False)
    u = np.zeros(6)
    u[4] = rig.valves[4].dead_zone + 0.01
    x0 = twin.true_cylinder_positions[2]
    forces, speeds, travel = [], [], []
    for _ in range(1500):
        twin.advance(u, 1e-3)
        s = twin.true_state
        forces.append(_pressure_force(rig, s, 2))
        speeds.append(s[2, V])
        travel.append(s[2, X] - x0)
    forces, speeds, travel = map(np.asarray, (forces, speeds, travel))
    slide = np.nonzero(speeds > 5e-4)[0]
    assert slide.size, "the piston never broke away"
    f_break = forces[slide[0]]
    assert c.coulomb_force_n < f_break < c.static_force_n * 1.02, f_break
    # Pre-sliding: before break-away the piston creeps elastically on the bristles, by a
    # few times F_S / sigma0 (50 um), not by millimetres.
    assert 0.0 < travel[slide[0] - 1] < 4.0 * c.static_force_n / c.lugre_sigma0_n_m
    # Rising force rate around break-away is slow: the ramp is quasi-static.
    rate = np.gradient(forces, 1e-3)[: slide[0]].max()
    assert rate < 30.0


def test_steady_sliding_friction_is_the_stribeck_curve(rig_flat):
    # Drive cylinder 3 with 3A filling and 3B venting; where the piston slides at nearly
    # constant speed (z' ~ 0, a ~ 0), the pressure force balances the steady LuGre force
    # g(v) sign(v) + sigma2 v with g(v) = F_C + (F_S - F_C) exp(-(v/v_s)^2).
    rig = rig_flat
    c = rig.cylinders[2]
    twin = Twin(rig, sensor_noise=False)
    u = np.zeros(6)
    u[4], u[5] = 0.15, -0.15
    states = []
    for _ in range(600):
        twin.advance(u, 1e-3)
        states.append(twin.true_state)
    states = np.array(states)
    x, v = states[:, 2, X], states[:, 2, V]
    acc = np.gradient(v, 1e-3)
    ok = (x > 0.1 * c.stroke_m) & (x < 0.9 * c.stroke_m) & (v > 2 * c.stribeck_velocity_m_s)
    assert ok.sum() > 20
    k = np.nonzero(ok)[0][np.argmin(np.abs(acc[ok]))]
    g = c.coulomb_force_n + (c.static_force_n - c.coulomb_force_n) * np.exp(
        -(v[k] / c.stribeck_velocity_m_s) ** 2)
    expected = g + c.lugre_sigma2_n_s_m * v[k] + c.reduced_mass_kg * acc[k]
    assert abs(_pressure_force(rig, states[k], 2) - expected) < 0.1
