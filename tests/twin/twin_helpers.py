"""Helpers of the twin tests: rig variants, the valve sequence, the scipy reference."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.integrate import solve_ivp

from tumourmimic.rig import RigParams
from tumourmimic.twin import NSTATE, state_derivative


def no_gravity(rig: RigParams) -> RigParams:
    return replace(rig, load=replace(rig.load, gravity_m_s2=0.0))


def no_leakage(rig: RigParams) -> RigParams:
    return replace(rig, valves=tuple(replace(v, leakage_fraction=0.0) for v in rig.valves))


def with_polytropic_exponent(rig: RigParams, n: float) -> RigParams:
    return replace(rig, pneumatics=replace(rig.pneumatics, polytropic_exponent=n))


def valve_sequence(n: int, dt: float = 1e-3) -> np.ndarray:
    """Antagonistic sinusoids per cylinder, amplitude 0.12 (dead zone 0.05): the pistons
    move a few mm at up to ~50 mm/s, stick at every reversal and stay clear of the stops."""
    t = (np.arange(n) + 0.5) * dt
    u = np.zeros((n, 6))
    for c in range(3):
        a = 0.12 * np.sin(2 * np.pi * (2.0 + 0.5 * c) * t + c)
        u[:, 2 * c] = a
        u[:, 2 * c + 1] = -a
    return u


# Absolute tolerances per state column (X, V, Z, P_A, P_B, M_A, M_B, SPOOL_A, SPOOL_B,
# SPOOL_VA, SPOOL_VB).
ATOL = np.tile(np.array([1e-12, 1e-10, 1e-14, 1e-6, 1e-6, 1e-17, 1e-17, 1e-12, 1e-12, 1e-9,
                         1e-9]), 3)


def radau_reference(rig: RigParams, state0: np.ndarray, u: np.ndarray, dt: float
                    ) -> np.ndarray:
    """Integrate the numpy model with Radau (rtol 1e-10), the inputs held over each sample:
    one solve_ivp per sample, so no step straddles an input jump. Returns (N+1, 3, NSTATE).
    """
    y = np.asarray(state0, dtype=float).ravel().copy()
    out = [y.copy()]
    first = None
    for k in range(u.shape[0]):
        uk = u[k]

        def f(_t, yy, uk=uk):
            return state_derivative(yy.reshape(3, NSTATE), uk, rig).ravel()

        sol = solve_ivp(f, (k * dt, (k + 1) * dt), y, method="Radau", rtol=1e-10, atol=ATOL,
                        first_step=first)
        assert sol.success, sol.message
        if sol.t.size > 2:
            first = min(float(np.diff(sol.t)[:-1].max()), dt)
        y = sol.y[:, -1]
        out.append(y.copy())
    return np.array(out).reshape(-1, 3, NSTATE)
