"""The ports where plant (twin or real rig) and controller meet.

Both sides agree on these layouts and nothing else: the controller never sees the plant's
state, only the sensor vector; the plant never sees the controller, only the valve vector.

Valve inputs, shape (6,), dimensionless in [-1, 1] (+ fills from supply, - vents to
ambient), in the order of :data:`tumourmimic.rig.params.VALVE_NAMES`::

    [u_1A, u_1B, u_2A, u_2B, u_3A, u_3B]

Sensor readings, shape (9,)::

    [alpha (rad, encoder), beta (rad, encoder), x_C3 (m, position sensor),
     p_1A, p_1B, p_2A, p_2B, p_3A, p_3B (Pa absolute, pressure sensors)]
"""

from __future__ import annotations

N_VALVE_INPUTS = 6
N_SENSORS = 9

SENSOR_ALPHA = 0
SENSOR_BETA = 1
SENSOR_X3 = 2
SENSOR_PRESSURE0 = 3


def valve_index(cylinder: int, chamber: int) -> int:
    """Index in the valve vector of ``cylinder`` (0, 1, 2) and ``chamber`` (0 = A, 1 = B)."""
    return 2 * cylinder + chamber


def pressure_sensor_index(cylinder: int, chamber: int) -> int:
    """Index in the sensor vector of the pressure of ``cylinder`` and ``chamber`` (0 = A, 1 = B)."""
    return SENSOR_PRESSURE0 + 2 * cylinder + chamber
