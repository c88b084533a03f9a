"""The digital twin as a plant: valve vector in, sensor vector out, true state on the side.

:class:`Twin` is the stand-in for the real rig. A controller (or an identification
experiment) talks to it only through the generic plant interface of
:mod:`tumourmimic.rig.ports`::

    sensors = plant.reset()              # (9,) readings at t = 0
    sensors = plant.advance(u6, dt_s)    # hold the (6,) valve vector for dt_s, read (9,)
    sensors = plant.read_sensors()       # the latest (9,) readings again
    rows = plant.hold_inputs(u6, dt_s, n, watch=..., span=...)  # n advance calls in one
                                         # compiled loop, optional early stop; (M, 9)

The evaluation reads the true state (:attr:`Twin.true_state`,
:attr:`Twin.true_end_effector`), never the sensors. :func:`simulate_valve_sequence` runs a
whole valve-input sequence in one compiled loop.

For closed loops that must run much faster than real time, call the kernels
:func:`tumourmimic.twin._kernels.advance_work` and :func:`~tumourmimic.twin._kernels.read_sensors`
from a compiled loop with :attr:`Twin.packed_params`; each Python call of
:meth:`Twin.advance` costs a few microseconds on top of the integration.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tumourmimic.errors import TumourMimicError
from tumourmimic.rig import kinematics
from tumourmimic.rig.params import N_CYLINDERS, RigParams
from tumourmimic.rig.ports import N_SENSORS, N_VALVE_INPUTS
from tumourmimic.twin import _kernels as k
from tumourmimic.twin.model import chamber_volumes, equilibrium_state

#: s, default integration step: classical RK4 at 0.1 ms (10 steps per 1 kHz sample).
DEFAULT_STEP_S = 1e-4

_N_NOISE = 7           # position sensor + six pressure sensors
_NOISE_BLOCK = 1024    # readings' noise drawn per block of samples


class TwinError(TumourMimicError):
    """An invalid request to the digital twin (wrong shape, step, piston index ...)."""


def _substeps(dt_s: float, step_s: float) -> int:
    # Whole number of RK4 steps per sample; the step shrinks to fit when dt_s is not a
    # multiple of step_s (never grows).
    n = round(dt_s / step_s)
    if n < 1 or abs(n * step_s - dt_s) > 1e-9 * dt_s:
        n = math.ceil(dt_s / step_s - 1e-9)
    return max(1, int(n))


def _valve_vector(u6: ArrayLike) -> NDArray[np.float64]:
    # Called once per controller sample: the common case (a float64 vector) is checked
    # without conversions; one sum tells whether any entry is NaN or infinite.
    u = u6 if type(u6) is np.ndarray and u6.dtype == np.float64 else np.asarray(
        u6, dtype=np.float64)
    if u.shape != (N_VALVE_INPUTS,):
        raise TwinError(f"valve vector must have shape (6,), got {u.shape}", source="u6")
    if not math.isfinite(u.sum()):
        raise TwinError("valve vector must be finite", source="u6")
    return np.ascontiguousarray(u)


def _check_positions(params: RigParams, x_c: ArrayLike | None) -> NDArray[np.float64] | None:
    if x_c is None:
        return None
    x = np.asarray(x_c, dtype=np.float64).reshape(-1)
    if x.shape != (N_CYLINDERS,):
        raise TwinError(f"cylinder positions must have shape (3,), got {x.shape}", source="x_c")
    for i, c in enumerate(params.cylinders):
        if not 0.0 <= x[i] <= c.stroke_m:
            raise TwinError(f"cylinder {i + 1} position {x[i] * 1e3:g} mm outside its stroke "
                            f"[0, {c.stroke_m * 1e3:g}] mm", source="x_c")
    return x


class Twin:
    """The digital twin of the 3-axis pneumatic rig.

    Parameters
    ----------
    params : RigParams
        The rig's true parameters (for instance from
        :func:`~tumourmimic.rig.mismatch.apply_mismatch`).
    step_s : float, s
        RK4 integration step (default :data:`DEFAULT_STEP_S`, 0.1 ms).
    seed : int
        Seed of the sensor-noise generator (numpy ``default_rng``).
    sensor_noise : bool
        False: readings are quantised but noise-free.

    Notes
    -----
    The state starts (and :meth:`reset` restarts) at rest at the home cylinder positions
    with pressures that balance the load (:func:`~tumourmimic.twin.model.equilibrium_state`).
    """

    def __init__(self, params: RigParams, *, step_s: float = DEFAULT_STEP_S, seed: int = 0,
                 sensor_noise: bool = True) -> None:
        if not (math.isfinite(step_s) and 0.0 < step_s <= 1e-2):
            raise TwinError(f"integration step must be in (0, 10 ms], got {step_s!r} s",
                            source="step_s")
        self.params = params
        self.step_s = float(step_s)
        self.sensor_noise = bool(sensor_noise)
        self._p = k.pack_params(params)
        self._work = np.empty((5, N_CYLINDERS, k.NSTATE))
        self._state = np.zeros((N_CYLINDERS, k.NSTATE))
        self._sensors = np.zeros(N_SENSORS)
        self._time = 0.0
        self._last_dt = -1.0
        self._last_substeps = 1
        self._seed(seed)
        self.reset()

    # ------------------------------------------------------------------ plant interface

    def reset(self, x_c: ArrayLike | None = None, *, seed: int | None = None
              ) -> NDArray[np.float64]:
        """Restart at rest, pressures balancing the load; release every clamped piston.

        Parameters
        ----------
        x_c : array-like, shape (3,), m, optional
            Cylinder positions to start at; the home positions when None.
        seed : int, optional
            Re-seed the sensor noise (otherwise its stream continues).

        Returns
        -------
        ndarray, shape (9,), the readings at t = 0
        """
        x = _check_positions(self.params, x_c)
        if seed is not None:
            self._seed(seed)
        for i in range(N_CYLINDERS):
            self._p[k.cylinder_offset(i) + k.TC_CLAMPED] = 0.0
        self._state[:] = equilibrium_state(self.params, x)
        self._time = 0.0
        self._read()
        return self._sensors.copy()

    def advance(self, u6: ArrayLike, dt_s: float) -> NDArray[np.float64]:
        """Hold the valve inputs for ``dt_s`` seconds, then read the sensors.

        Parameters
        ----------
        u6 : array-like, shape (6,), ``[u_1A, u_1B, u_2A, u_2B, u_3A, u_3B]``, saturated to
            [-1, 1] by the valves
        dt_s : float, s, > 0 (integrated with whole RK4 steps no longer than ``step_s``)

        Returns
        -------
        ndarray, shape (9,), the readings at the end of the interval
        """
        u = _valve_vector(u6)
        if dt_s != self._last_dt:
            if not (math.isfinite(dt_s) and dt_s > 0.0):
                raise TwinError(f"time step must be > 0, got {dt_s!r} s", source="dt_s")
            self._last_dt = dt_s
            self._last_substeps = _substeps(dt_s, self.step_s)
        k.advance_work(self._state, u, self._p, float(dt_s), self._last_substeps, self._work)
        self._time += dt_s
        self._read()
        return self._sensors.copy()

    def hold_inputs(self, u6: ArrayLike, dt_s: float, n_samples: int, *,
                    watch: Sequence[int] = (), span: float = math.inf,
                    after: int = 0) -> NDArray[np.float64]:
        """Hold one valve vector for up to ``n_samples`` samples, reading after each.

        The same as ``n_samples`` calls of :meth:`advance` (same state, readings, noise
        stream and time), in one compiled loop, except that it stops early after the
        first sample ``k > after`` (0-based) at which every reading of ``watch`` has moved
        at least ``span`` from the readings at the call: ``|s_k[j] - s_start[j]| >= span``
        for all ``j`` in ``watch``. The blocked-piston step test of the valve
        identification ("hold u until the pressures have crossed the range").

        Parameters
        ----------
        u6 : array-like, shape (6,), valve inputs held throughout
        dt_s : float, s, sample length
        n_samples : int, >= 0, most samples
        watch : sensor indices of the stop test (port layout); empty: no stop test
        span : float, units of the watched readings (Pa for pressures); inf: no stop test
        after : int, the stop test starts after this sample index

        Returns
        -------
        ndarray, shape (M, 9), the readings after each of the M <= n_samples samples
        """
        u = _valve_vector(u6)
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise TwinError(f"time step must be > 0, got {dt_s!r} s", source="dt_s")
        n = int(n_samples)
        if n < 0:
            raise TwinError(f"number of samples must be >= 0, got {n_samples!r}",
                            source="n_samples")
        idx = np.asarray(watch, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= N_SENSORS):
            raise TwinError(f"sensor indices must be in [0, {N_SENSORS}), got {list(idx)}",
                            source="watch")
        if dt_s != self._last_dt:
            self._last_dt = dt_s
            self._last_substeps = _substeps(dt_s, self.step_s)
        out = np.empty((n, N_SENSORS))
        if n == 0:
            return out
        stop = float(span) if idx.size else math.inf
        done = k.hold_inputs(self._state, u, self._p, float(dt_s), self._last_substeps,
                             self._upcoming_noise(n), self._sensors.copy(), idx, stop,
                             int(after), self._work, out)
        if self.sensor_noise:
            self._noise_next += done
        for _ in range(done):  # the same float sum as ``done`` advance calls
            self._time += dt_s
        self._sensors[:] = out[done - 1]
        return out[:done]

    def read_sensors(self) -> NDArray[np.float64]:
        """The latest readings (taken at the current time), shape (9,), port layout."""
        return self._sensors.copy()

    # ------------------------------------------------------------------ experiments

    def clamp_piston(self, cylinder: int, x: float | None = None) -> None:
        """Hold a piston in place, as for a blocked-piston valve identification.

        While clamped, ``x' = v' = z' = 0`` and the chambers see a fixed volume, so
        ``p' = n R T m' / V``. Moving the piston to ``x`` first compresses or expands the
        trapped air polytropically (masses kept).

        Parameters
        ----------
        cylinder : int, 0, 1 or 2
        x : float, m, optional: clamp at this position instead of where the piston is
        """
        i = self._cylinder(cylinder)
        s = self._state
        if x is not None:
            stroke = self.params.cylinders[i].stroke_m
            if not 0.0 <= x <= stroke:
                raise TwinError(f"clamp position {x * 1e3:g} mm outside the stroke "
                                f"[0, {stroke * 1e3:g}] mm", source="x")
            old = chamber_volumes(s[:, k.X], self.params)[i]
            s[i, k.X] = x
            new = chamber_volumes(s[:, k.X], self.params)[i]
            n = self.params.pneumatics.polytropic_exponent
            s[i, k.P_A] *= (old[0] / new[0]) ** n
            s[i, k.P_B] *= (old[1] / new[1]) ** n
        s[i, k.V] = 0.0
        s[i, k.Z] = 0.0
        self._p[k.cylinder_offset(i) + k.TC_CLAMPED] = 1.0
        self._read()

    def release_piston(self, cylinder: int) -> None:
        """Let a clamped piston move again (from rest, bristles relaxed)."""
        i = self._cylinder(cylinder)
        self._p[k.cylinder_offset(i) + k.TC_CLAMPED] = 0.0

    def clamped(self) -> tuple[bool, bool, bool]:
        """Which pistons are held."""
        return tuple(bool(self._p[k.cylinder_offset(i) + k.TC_CLAMPED])  # type: ignore[return-value]
                     for i in range(N_CYLINDERS))

    # ------------------------------------------------------------------ truth

    @property
    def time_s(self) -> float:
        """s, time since the last :meth:`reset`."""
        return self._time

    @property
    def true_state(self) -> NDArray[np.float64]:
        """Copy of the state, shape (3, NSTATE), layout of :mod:`tumourmimic.twin._kernels`."""
        return self._state.copy()

    @property
    def true_cylinder_positions(self) -> NDArray[np.float64]:
        """m, shape (3,), the true piston positions x_C."""
        return self._state[:, k.X].copy()

    @property
    def true_end_effector(self) -> NDArray[np.float64]:
        """m, shape (3,), the true end-effector position (LR, AP, CC) from the home pose."""
        return kinematics.end_effector_from_cylinders(self._state[:, k.X], self.params.geometry)

    @property
    def packed_params(self) -> NDArray[np.float64]:
        """The kernels' parameter vector (includes the clamp flags); do not modify."""
        return self._p

    def valve_mass_flows(self) -> NDArray[np.float64]:
        """kg/s, shape (3, 2), the true mass flows into the chambers (A, B) right now."""
        out = np.empty((N_CYLINDERS, 2))
        for i in range(N_CYLINDERS):
            for ch, (col_s, col_p) in enumerate(((k.SPOOL_A, k.P_A), (k.SPOOL_B, k.P_B))):
                out[i, ch] = k.valve_mass_flow(self._state[i, col_s], self._state[i, col_p],
                                               self._p, k.valve_offset(2 * i + ch))
        return out

    # ------------------------------------------------------------------ internals

    def _cylinder(self, cylinder: int) -> int:
        if cylinder not in (0, 1, 2):
            raise TwinError(f"cylinder index must be 0, 1 or 2, got {cylinder!r}",
                            source="cylinder")
        return int(cylinder)

    def _seed(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        self._noise = np.zeros((_NOISE_BLOCK, _N_NOISE))
        self._noise_next = _NOISE_BLOCK
        self._zeros = np.zeros(_N_NOISE)

    def _read(self) -> None:
        if self.sensor_noise:
            if self._noise_next == self._noise.shape[0]:
                if self._noise.shape[0] != _NOISE_BLOCK:
                    self._noise = np.empty((_NOISE_BLOCK, _N_NOISE))
                self._rng.standard_normal(out=self._noise)
                self._noise_next = 0
            row = self._noise[self._noise_next]
            self._noise_next += 1
        else:
            row = self._zeros
        k.read_sensors(self._state, self._p, row, self._sensors)

    def _upcoming_noise(self, n: int) -> NDArray[np.float64]:
        # The next n rows of the noise stream, not consumed: blocks are drawn exactly as
        # _read draws them, so any mix of advance and hold_inputs reads one stream.
        if not self.sensor_noise:
            return np.zeros((n, _N_NOISE))
        while self._noise.shape[0] - self._noise_next < n:
            block = np.empty((_NOISE_BLOCK, _N_NOISE))
            self._rng.standard_normal(out=block)
            self._noise = np.concatenate((self._noise[self._noise_next:], block))
            self._noise_next = 0
        return self._noise[self._noise_next:self._noise_next + n]


@dataclass(frozen=True)
class ValveSequenceResult:
    """Result of :func:`simulate_valve_sequence`.

    Attributes
    ----------
    t_s : ndarray, shape (N + 1,), s, sample times ``k dt``
    u : ndarray, shape (N, 6), the valve inputs (u[k] held over [t_k, t_k+1))
    states : ndarray, shape (N + 1, 3, NSTATE), true states at ``t_s``
    sensors : ndarray, shape (N + 1, 9), readings at ``t_s`` (port layout)
    """

    t_s: NDArray[np.float64]
    u: NDArray[np.float64]
    states: NDArray[np.float64]
    sensors: NDArray[np.float64]

    @property
    def cylinder_positions(self) -> NDArray[np.float64]:
        """m, shape (N + 1, 3), true piston positions."""
        return self.states[:, :, k.X]

    @property
    def pressures(self) -> NDArray[np.float64]:
        """Pa absolute, shape (N + 1, 3, 2), true chamber pressures (A, B)."""
        return self.states[:, :, [k.P_A, k.P_B]]


def simulate_valve_sequence(params: RigParams, u_seq: ArrayLike, dt_s: float, *,
                            step_s: float = DEFAULT_STEP_S, x_c0: ArrayLike | None = None,
                            state0: ArrayLike | None = None, seed: int = 0,
                            sensor_noise: bool = True) -> ValveSequenceResult:
    """Run an open-loop valve-input sequence on the twin in one compiled loop.

    Parameters
    ----------
    params : RigParams
    u_seq : array-like, shape (N, 6), valve inputs, ``u_seq[k]`` held over sample k
    dt_s : float, s, sample length
    step_s : float, s, RK4 step (whole steps per sample, shortened to fit)
    x_c0 : array-like, shape (3,), m, start at rest here (default home), pressures
        balancing the load; ignored when ``state0`` is given
    state0 : array-like, shape (3, NSTATE), optional: explicit initial state
    seed : int, seed of the sensor noise; the readings equal those of a :class:`Twin`
        with the same seed advanced sample by sample
    sensor_noise : bool

    Returns
    -------
    ValveSequenceResult
    """
    u = np.ascontiguousarray(u_seq, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] != N_VALVE_INPUTS:
        raise TwinError(f"valve sequence must have shape (N, 6), got {u.shape}", source="u_seq")
    if not np.all(np.isfinite(u)):
        raise TwinError("valve sequence must be finite", source="u_seq")
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise TwinError(f"sample length must be > 0, got {dt_s!r} s", source="dt_s")
    if not (math.isfinite(step_s) and 0.0 < step_s <= 1e-2):
        raise TwinError(f"integration step must be in (0, 10 ms], got {step_s!r} s",
                        source="step_s")
    if state0 is not None:
        state = np.array(state0, dtype=np.float64)
        if state.shape != (N_CYLINDERS, k.NSTATE):
            raise TwinError(f"initial state must have shape (3, {k.NSTATE}), got {state.shape}",
                            source="state0")
    else:
        state = equilibrium_state(params, _check_positions(params, x_c0))
    n = u.shape[0]
    noise = np.zeros((n + 1, _N_NOISE))
    if sensor_noise:
        # Same stream as a Twin reading sample by sample (blocks of _NOISE_BLOCK rows).
        rng = np.random.default_rng(seed)
        blocks = -(-(n + 1) // _NOISE_BLOCK)
        noise = rng.standard_normal((blocks * _NOISE_BLOCK, _N_NOISE))[: n + 1]
    states = np.empty((n + 1, N_CYLINDERS, k.NSTATE))
    sensors = np.empty((n + 1, N_SENSORS))
    k.simulate(state, u, k.pack_params(params), float(dt_s), _substeps(dt_s, step_s), noise,
               states, sensors)
    return ValveSequenceResult(t_s=np.arange(n + 1) * dt_s, u=u, states=states, sensors=sensors)
