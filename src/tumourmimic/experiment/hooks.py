"""The between-chunk hook of a run: live data out, stop and e-stop requests in.

:func:`~tumourmimic.experiment.runner.run_experiment` runs the closed loop in chunks of
``chunk_s`` (default :data:`DEFAULT_CHUNK_S`, 0.1 s of samples) when it is given
``on_chunk``, and calls ``on_chunk(chunk)`` in Python after every chunk with a
:class:`Chunk` of what those samples did. Its return value steers the run:

- ``None`` or :data:`CONTINUE`: carry on;
- :data:`STOP`: a clean stop between trials: the trial (or lead-in) under way is
  finished, no further trial starts, the lead-out (periodic motion) brings the rig back
  to rest, and the run ends; the completed trials keep their metrics;
- :data:`ESTOP`: the safe state at once (all valves closed, reference frozen) from the
  next sample, held for the supervisor's hold time (0.5 s) so that the outcome is
  recorded; the piece under way is kept, marked incomplete, and the run ends.

The result says what happened under ``RunResult.stop`` (``summary()["stopped"]``).
Chunking changes no number: a chunked run equals the unchunked one bit for bit.

The hook is where anything that must react while a run is under way plugs in: the CLI's
SIGINT/SIGTERM handling (a signal handler sets a flag, the hook returns :data:`ESTOP`),
a console's stop and e-stop buttons, live plots. It runs in the thread that runs the
experiment; it should return quickly (a chunk of the twin takes about a millisecond).
The hook is not called during the safe-state hold after a trip or an e-stop.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tumourmimic.rig import kinematics
from tumourmimic.rig.params import Geometry

#: Return values of a chunk hook.
CONTINUE = "continue"
STOP = "stop"
ESTOP = "estop"
ACTIONS = (CONTINUE, STOP, ESTOP)

#: Default chunk length, s of samples.
DEFAULT_CHUNK_S = 0.1


@dataclass(frozen=True)
class Chunk:
    """The samples of one chunk of a run (``M`` rows, at the control rate).

    Attributes
    ----------
    piece : "lead-in", "trial" or "lead-out"
    trial : 1-based trial index during a trial, 0 in the lead-in and lead-out
    t_s : (M,), s from the start of the run (the same times as the recorded series)
    r_ref : (M, 3), m, reference end effector (LR, AP, CC) from home
    x_d : (M, 3), m, cylinder positions sent to the controller (reference + ILC,
        after the reference guard; as planned, before a trip froze it)
    sensors : (M, 9), the readings (layout of :mod:`tumourmimic.rig.ports`: alpha,
        beta rad, x_C3 m, six chamber pressures Pa abs)
    u : (M, 6), valve commands in [-1, 1] (1A, 1B, 2A, 2B, 3A, 3B)
    x_true : (M, 3), m, true cylinder positions; None on a real rig
    p_true : (M, 6), Pa abs, true chamber pressures; None on a real rig
    safe_state : True once the safe state is latched (a supervisor trip or an e-stop)
    geometry : the geometry measured angles and end-effector positions are mapped with

    The arrays are read-only views of the run's own buffers (those rows never change
    again, so a consumer may keep them); :attr:`x_meas`, :attr:`p_meas`, :attr:`r_meas`
    and :attr:`r_true` are computed on first use, so a hook that only looks at the time
    costs next to nothing.
    """

    piece: str
    trial: int
    t_s: np.ndarray
    r_ref: np.ndarray
    x_d: np.ndarray
    sensors: np.ndarray
    u: np.ndarray
    x_true: np.ndarray | None = None
    p_true: np.ndarray | None = None
    safe_state: bool = False
    geometry: Geometry | None = field(default=None, repr=False)

    @functools.cached_property
    def x_meas(self) -> np.ndarray:
        """(M, 3), m: measured cylinder positions (``T1^-1`` of the encoder angles, the
        position sensor), as in the recorded series."""
        x = kinematics.t1_inverse(self.sensors[:, :3].copy(), self._geometry())
        x[:, 2] = self.sensors[:, 2]
        return x

    @property
    def p_meas(self) -> np.ndarray:
        """(M, 6), Pa abs: measured chamber pressures (1A, 1B, 2A, 2B, 3A, 3B)."""
        return self.sensors[:, 3:]

    @functools.cached_property
    def r_meas(self) -> np.ndarray:
        """(M, 3), m: end effector from the measured cylinder positions."""
        return kinematics.end_effector_from_cylinders(self.x_meas, self._geometry())

    @functools.cached_property
    def r_true(self) -> np.ndarray | None:
        """(M, 3), m: true end effector (None on a real rig)."""
        if self.x_true is None:
            return None
        return kinematics.end_effector_from_cylinders(self.x_true, self._geometry())

    def _geometry(self) -> Geometry:
        if self.geometry is None:
            raise ValueError("this chunk carries no geometry to map positions with")
        return self.geometry


#: ``on_chunk(chunk) -> None | "continue" | "stop" | "estop"``.
ChunkHook = Callable[[Chunk], "str | None"]


def check_action(action: object) -> str:
    """The hook's return value as one of :data:`ACTIONS` (None means continue)."""
    if action is None:
        return CONTINUE
    if action not in ACTIONS:
        raise ValueError(f"a chunk hook returns None or one of {', '.join(ACTIONS)}, "
                         f"not {action!r}")
    return str(action)
