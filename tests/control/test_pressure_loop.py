"""Pressure loop on the twin with the pistons clamped: a 5 kPa step.

Stated performance at the default settings (the valves' spool lag, dead zone and the
pressure-sensor noise of the twin included): 10-90 % rise time <= 25 ms (the shipped
loop has its pole at 5 ms and the spool pole at the spool's own lag, tuned under the
valve-duty budget; it was <= 4 ms at
the earlier, chattering 0.53 ms), overshoot
<= 1 kPa, mean error over the last 50 ms <= 0.5 kPa, on all six chambers.
"""

from __future__ import annotations

import math

import numpy as np

from tumourmimic.control.identification import chamber_volumes
from tumourmimic.control.parameters import load_controller_params
from tumourmimic.control.pressure_loop import chamber_command, pressure_loop_gains
from tumourmimic.twin import P_A, P_B, Twin

STEP_PA = 5e3


def test_pressure_step(identified, true_rig, nominal):
    settings = load_controller_params()
    dt = settings.rates.dt_s
    table = identified.valve_map.packed()
    twin = Twin(true_rig, seed=3)
    sensors = twin.reset()
    for i in range(3):
        twin.clamp_piston(i)
    vols = chamber_volumes(np.asarray(nominal.geometry.home_cylinder_position_m), nominal)
    pn = nominal.pneumatics
    rt = pn.gas_constant_j_kg_k * pn.supply_temperature_k
    s_hat = np.zeros(6)
    gains = []
    for v in nominal.valves:
        kp, g = pressure_loop_gains(dt, v.spool_lag_s,
                                    settings.cascaded.pressure_time_constant_s,
                                    settings.cascaded.spool_pole_s)
        gains.append((kp, g, math.exp(-dt / v.spool_lag_s)))
    p_start = sensors[3:9].copy()
    n_pre, n = 50, 200
    true_p = np.empty((n, 6))
    for k in range(n):
        p_d = p_start + (STEP_PA if k >= n_pre else 0.0)
        u = np.empty(6)
        for ch in range(6):
            kp, g, a = gains[ch]
            u[ch], s_hat[ch] = chamber_command(table, ch, p_d[ch], 0.0, sensors[3 + ch],
                                               vols[ch], 0.0, kp, g, s_hat[ch], a,
                                               pn.polytropic_exponent, rt)
        sensors = twin.advance(u, dt)
        st = twin.true_state
        true_p[k] = st[:, [P_A, P_B]].ravel()   # valve order 1A, 1B, 2A ...
    rise = true_p[n_pre - 1:] - p_start
    for ch in range(6):
        r = rise[:, ch]
        t10 = int(np.argmax(r >= 0.1 * STEP_PA))
        t90 = int(np.argmax(r >= 0.9 * STEP_PA))
        assert 0 < t90 - t10 <= 25, (ch, t90 - t10)
        assert r.max() - STEP_PA <= 1e3, ch
        assert abs(np.mean(r[-50:]) - STEP_PA) <= 0.5e3, ch
