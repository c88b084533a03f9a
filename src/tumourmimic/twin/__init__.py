"""The digital twin of the 3-axis pneumatic rig: the physical "truth" a controller faces.

Valves (spool lag, dead zone, ISO 6358 flow, leakage), polytropic chambers, pistons with
LuGre friction, configuration-dependent gravity load and end stops, and the sensors
(encoders, position sensor, pressure sensors), integrated by a compiled fixed-step RK4.

- :class:`Twin`: the plant (``reset``, ``advance(u6, dt_s) -> sensors``, ``read_sensors``),
  true state, clamped-piston experiments.
- :func:`simulate_valve_sequence`: an open-loop valve sequence in one compiled loop.
- :func:`state_derivative`: the same model in plain numpy, the reference for scipy.
- :func:`pack_params` and the state layout names ``X, V, Z, P_A, P_B, M_A, M_B, SPOOL_A,
  SPOOL_B, SPOOL_VA, SPOOL_VB`` for compiled loops that call the kernels in
  :mod:`tumourmimic.twin._kernels`.

This package never imports :mod:`tumourmimic.control` or :mod:`tumourmimic.learning`.
"""

from __future__ import annotations

from tumourmimic.twin._kernels import (
    M_A,
    M_B,
    NSTATE,
    P_A,
    P_B,
    SPOOL_A,
    SPOOL_B,
    SPOOL_VA,
    SPOOL_VB,
    STATE_NAMES,
    V,
    X,
    Z,
    pack_params,
)
from tumourmimic.twin.model import equilibrium_state, load_forces, state_derivative, valve_flows
from tumourmimic.twin.plant import (
    DEFAULT_STEP_S,
    Twin,
    TwinError,
    ValveSequenceResult,
    simulate_valve_sequence,
)

__all__ = [
    "DEFAULT_STEP_S",
    "M_A",
    "M_B",
    "NSTATE",
    "P_A",
    "P_B",
    "SPOOL_A",
    "SPOOL_B",
    "SPOOL_VA",
    "SPOOL_VB",
    "STATE_NAMES",
    "Twin",
    "TwinError",
    "V",
    "ValveSequenceResult",
    "X",
    "Z",
    "equilibrium_state",
    "load_forces",
    "pack_params",
    "simulate_valve_sequence",
    "state_derivative",
    "valve_flows",
]
