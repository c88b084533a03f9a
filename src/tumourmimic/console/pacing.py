"""Pace a simulated run to the wall clock, so that the operator sees it as it happens.

The offline loop runs the twin about 150 times faster than real time. A console shows a
run as a real rig would perform it: after each chunk of the closed loop the worker waits
until the wall clock has reached the chunk's simulated end time,

.. math::

    w_{due}(t) = w_0 + \\frac{t - t_0}{s} + P,

(``w_0`` the wall time at the first chunk, ``t_0`` its simulated start, ``s`` the speed,
``1`` for real time, ``P`` the time spent paused), and only then publishes the chunk. A
chunk is therefore never shown before it "happened"; it is late by the time it takes to
reach the browser (the console's refresh period plus the network), which the console
displays. The wait is on an event, so an e-stop ends it at once.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


class Pacer:
    """Wall-clock pacing of simulated time (see the module docstring).

    Parameters
    ----------
    speed : simulated seconds per wall second (1.0: real time); ``None`` or ``inf``: no
        pacing (as fast as the loop runs)
    wake : an event that ends any wait early (the e-stop)
    clock : the wall clock, s (``time.monotonic`` unless a test gives its own)
    """

    def __init__(self, speed: float | None = 1.0, *, wake: threading.Event | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if speed is not None and not speed > 0:
            raise ValueError("the speed must be positive")
        self.speed = None if speed is None or speed == float("inf") else float(speed)
        self.wake = wake or threading.Event()
        self.clock = clock
        self._w0: float | None = None
        self._t0 = 0.0
        self._paused = 0.0

    def due(self, t_sim_s: float) -> float:
        """Wall time at which simulated time ``t_sim_s`` is reached."""
        if self._w0 is None:
            self._w0, self._t0 = self.clock(), t_sim_s
        if self.speed is None:
            return self._w0
        return self._w0 + (t_sim_s - self._t0) / self.speed + self._paused

    def wait_until(self, t_sim_s: float) -> float:
        """Block until ``t_sim_s`` is due (or ``wake`` is set); return the lateness, s.

        Unpaced (``speed`` None) nothing is ever late: a chunk is due when it comes.
        """
        target = self.due(t_sim_s)
        if self.speed is None:
            return 0.0
        remaining = target - self.clock()
        if remaining > 0:
            self.wake.wait(remaining)
        return max(0.0, self.clock() - target)

    def add_pause(self, seconds: float) -> None:
        """Shift the schedule by a pause of ``seconds`` of wall time."""
        self._paused += max(0.0, seconds)
