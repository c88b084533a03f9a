r"""The commissioning experiments: what is driven, what is recorded, what stops it.

Every experiment talks to the rig only through the plant interface of
:class:`~tumourmimic.control.identification.Plant` (``reset``, ``hold_pistons``,
``advance`` and, when the plant has it, the batched ``hold_inputs``): the digital twin by
default, a real rig through its I/O otherwise. The sequence (:func:`run_commissioning`):

1. ``supply``: pistons held, all six chambers vented then fed fully. The fed pressures
   must reach half the nominal supply gauge pressure (else the supply is off); the
   plateau is the measured supply pressure.
2. ``zero``: each cylinder in turn is pushed gently against its A-side end stop
   (``x = 0``) and then its B-side end stop (``x = L``) with the driving force limited to
   :attr:`CommissionSettings.stop_force_n`. The readings there, against the known stop
   positions (kinematics), give the zero offset of the position sensor and of the two
   encoders; the distance between the stops against the stroke gives their scale.
3. ``blocked``: the pistons are moved to each position of
   :attr:`CommissionSettings.hold_positions_m` and held; every chamber is vented, fed
   fully, then vented fully again. The rate of charge and discharge,
   ``p' = n R T m'(C, b, p) / (V_0 + A x)``, seen at three chamber volumes separates the
   valve conductance ``C`` and critical pressure ratio ``b`` from the dead volume ``V_0``.
4. ``sweep``: meter-out constant-velocity sweeps of each cylinder in both directions (one
   chamber fed at full supply, the other vented through a small opening: the choked vent
   flow sets the speed) at several speeds; at constant speed the pneumatic force equals
   the friction at that speed plus the gravity load, and the two directions separate them.
5. ``breakaway``: from rest, the pneumatic force of one cylinder follows a slow ramp
   (closed loop on the measured pressures), in both directions; the force at which the
   piston breaks away is the static friction plus the load.
6. ``step``: pressure-difference pulses while sliding, in both directions, at two sliding
   speeds; the response to the force step gives the moving mass (at the faster slide,
   where the Stribeck term has died away) and the Stribeck velocity (at the slower).
7. ``oscillation``: a meter-out slide (the vent input that slid this cylinder at 25 mm/s
   in its own sweeps and steps; the modulation speeds it up to about 40 mm/s) with the
   vent input modulated by two sines (20 and 47 Hz); the speed never drops near zero, so
   the friction stays in its smooth sliding branch and, at each excitation frequency,
   the measured force and position obey
   :math:`\hat F = (k - m \omega^2 + i \omega c) \hat x`: the moving mass without any
   friction or pneumatic model.

Safety: the commanded inputs are small where the piston moves (limited speed), the force
against a stop is limited, every experiment except ``zero`` keeps the pistons inside
:attr:`CommissionSettings.stroke_window_m`, and the commissioning supervisor
(:class:`Watchdog`) checks every chunk of readings: pressures inside their range, measured
positions inside the experiment's window, speed below :attr:`CommissionSettings.max_speed_m_s`.
A failed check closes every valve (the safe state of :mod:`tumourmimic.control.supervisor`)
and ends commissioning with :class:`CommissioningError`, which carries the records taken so
far. A piston that does not move under a drive that must move it, or a supply that does
not fill the chambers, also ends it, with a message that says so.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tumourmimic.control.identification import Plant, cylinder_positions_from_sensors
from tumourmimic.control.identification import hold_inputs as _hold_inputs
from tumourmimic.errors import TumourMimicError
from tumourmimic.rig import kinematics
from tumourmimic.rig.params import N_CYLINDERS, RigParams
from tumourmimic.rig.ports import N_SENSORS, N_VALVE_INPUTS, SENSOR_PRESSURE0

EXPERIMENTS = ("supply", "zero", "blocked", "sweep", "breakaway", "step", "oscillation")


class CommissioningError(TumourMimicError):
    """Commissioning stopped: a broken rig, a tripped limit. ``records`` holds what was measured."""

    def __init__(self, message: str, *, source: str | None = None,
                 records: list[Record] | None = None, check: str = ""):
        super().__init__(message, source=source)
        self.records: list[Record] = records if records is not None else []
        #: which supervisor check tripped ("pressure", "window", "speed"), "" otherwise
        self.check = check


#: How often :meth:`Session.move_to` starts a speed-tripped move again, each time with
#: half the drive (one retry sufficed on the dev twins that tripped in a move)
MOVE_RETRIES = 2


@dataclass(frozen=True)
class CommissionSettings:
    """Limits and design of the experiments (SI units).

    Attributes
    ----------
    dt_s : s, sample time of every record (the control rate)
    chunk_s : s, readings between two supervisor checks
    max_speed_m_s : m/s, piston speed limit (the supervisor trips above it)
    stroke_window_m : m, (low, high) positions every experiment but ``zero`` stays inside
    stop_force_n : N, largest pneumatic force pushing a piston against its end stop
    approach_input : valve input of the feeding and venting valve while approaching a stop
    hold_positions_m : m, piston positions of the blocked-piston charge/discharge
    charge_s : s, length of each charge and discharge record
    sweep_vent_inputs : vent-valve inputs of the meter-out sweeps (slow to fast)
    sweep_max_s : s, longest sweep
    breakaway_rate_n_s : N/s, slope of the breakaway test's force ramp
    breakaway_max_force_n : N, largest pneumatic force of the breakaway ramp
    breakaway_max_s : s, longest breakaway ramp
    breakaway_move_m : m, displacement that marks the breakaway
    breakaway_stop_m : m, displacement that ends the breakaway record
    step_vent_inputs, step_input, step_lead_s, step_on_s, step_record_s : the sliding
        sweeps' vent inputs (one step each: at the slower the Stribeck term still acts,
        at the faster, about 40 mm/s, it has died away), the pulse's vent input, and the
        times before, of and after it
    oscillation_speed_m_s : m/s, mean sliding speed of the oscillation records
    oscillation_freqs_hz : Hz, frequencies of the vent-input modulation
    oscillation_amplitudes : valve-input amplitude of each sine (the vent valve's input
        swings by their sum; larger at the higher frequency, where the chamber's pressure
        answers less)
    oscillation_lead_s : s, unmodulated slide before the modulation starts
    oscillation_max_s : s, longest oscillation record
    """

    dt_s: float = 1.0e-3
    chunk_s: float = 0.01
    max_speed_m_s: float = 0.08
    stroke_window_m: tuple[float, float] = (0.004, 0.046)
    stop_force_n: float = 15.0
    approach_input: float = 0.1
    hold_positions_m: tuple[float, ...] = (0.006, 0.025, 0.044)
    charge_s: float = 0.3
    sweep_vent_inputs: tuple[float, ...] = (0.064, 0.07, 0.08, 0.095, 0.12)
    sweep_max_s: float = 6.0
    breakaway_rate_n_s: float = 4.0
    breakaway_max_force_n: float = 30.0
    breakaway_max_s: float = 8.0
    breakaway_move_m: float = 1.0e-4
    breakaway_stop_m: float = 5.0e-4
    step_vent_inputs: tuple[float, ...] = (0.08, 0.16)
    step_input: float = 0.4
    step_lead_s: float = 0.7
    step_on_s: float = 0.015
    step_record_s: float = 0.15
    oscillation_speed_m_s: float = 0.025
    oscillation_freqs_hz: tuple[float, ...] = (20.0, 47.0)
    oscillation_amplitudes: tuple[float, ...] = (0.08, 0.16)
    oscillation_lead_s: float = 0.3
    oscillation_max_s: float = 2.0
    experiments: tuple[str, ...] = EXPERIMENTS
    cylinders: tuple[int, ...] = (0, 1, 2)


@dataclass
class Record:
    """One recorded experiment: inputs and readings at every sample.

    ``u[k]`` (shape (N, 6)) is held over sample ``k``; ``sensors[k]`` (shape (N + 1, 9))
    are the readings at its start (``sensors[0]`` before the first input). ``meta`` says
    which experiment, cylinder, direction and setting it is.
    """

    name: str
    kind: str
    u: np.ndarray
    sensors: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)


class Watchdog:
    """The commissioning supervisor: plausibility and safety limits on every chunk.

    It sees what any supervisor sees: the readings, the nominal rig and the experiment's
    limits. Checks: every pressure inside ``[p_0 - 20 kPa, 1.1 p_S + 20 kPa]``; every
    measured position inside the window ``[low, high]`` (end stops: the stroke plus 1 mm);
    the speed over the chunk at most ``max_speed_m_s``.
    """

    def __init__(self, nominal: RigParams, settings: CommissionSettings):
        pn = nominal.pneumatics
        self.p_low = pn.ambient_pressure_pa - 2.0e4
        self.p_high = 1.1 * pn.supply_pressure_pa + 2.0e4
        self.settings = settings

    def check(self, x: np.ndarray, p: np.ndarray, window: tuple[np.ndarray, np.ndarray],
              where: str) -> None:
        """Raise :class:`CommissioningError` on the first failed check.

        ``x``: (M, 3) measured positions, ``p``: (M, 6) pressures of the chunk.
        """
        bad = (p < self.p_low) | (p > self.p_high) | ~np.isfinite(p)
        if np.any(bad):
            k, j = np.argwhere(bad)[0]
            raise CommissioningError(
                f"pressure reading {p[k, j] / 1e5:.3f} bar of chamber {j // 2 + 1}"
                f"{'AB'[j % 2]} outside [{self.p_low / 1e5:.2f}, {self.p_high / 1e5:.2f}] bar "
                "(sensor or supply fault); valves closed", source=where, check="pressure")
        low, high = window
        out = (x < low) | (x > high) | ~np.isfinite(x)
        if np.any(out):
            k, i = np.argwhere(out)[0]
            raise CommissioningError(
                f"cylinder {i + 1} at {x[k, i] * 1e3:.2f} mm left the experiment's window "
                f"[{low[i] * 1e3:.1f}, {high[i] * 1e3:.1f}] mm; valves closed", source=where,
                check="window")
        if x.shape[0] >= 2:
            dt = self.settings.dt_s * (x.shape[0] - 1)
            speed = np.abs(x[-1] - x[0]) / dt
            if np.any(speed > self.settings.max_speed_m_s):
                i = int(np.argmax(speed))
                raise CommissioningError(
                    f"cylinder {i + 1} moved at {speed[i] * 1e3:.0f} mm/s, above the limit "
                    f"{self.settings.max_speed_m_s * 1e3:.0f} mm/s; valves closed",
                    source=where, check="speed")


def pneumatic_force(p6: np.ndarray, nominal: RigParams) -> np.ndarray:
    r"""Pneumatic piston forces ``F = A_A p_A - A_B p_B - p_0 (A_A - A_B)``, N, shape (..., 3)."""
    p = np.asarray(p6, dtype=float)
    p0 = nominal.pneumatics.ambient_pressure_pa
    out = np.empty((*p.shape[:-1], N_CYLINDERS))
    for i, c in enumerate(nominal.cylinders):
        aa, ab = c.area_a_m2, c.area_b_m2
        out[..., i] = aa * p[..., 2 * i] - ab * p[..., 2 * i + 1] - p0 * (aa - ab)
    return out


def positions_from_sensors(sensors: np.ndarray, nominal: RigParams,
                           offsets: np.ndarray | None = None) -> np.ndarray:
    """Cylinder positions (m, shape (M, 3)) from readings (M, 9), minus the zero offsets (m)."""
    s = np.atleast_2d(np.asarray(sensors, dtype=float))
    phi = np.column_stack((s[:, 0], s[:, 1], np.zeros(s.shape[0])))
    x = np.atleast_2d(kinematics.t1_inverse(phi, nominal.geometry))
    x[:, 2] = s[:, 2]
    if offsets is not None:
        x = x - np.asarray(offsets)[None, :]
    return x


class Session:
    """The running commissioning: plant, limits, records, and the latest readings."""

    def __init__(self, plant: Plant, nominal: RigParams, settings: CommissionSettings,
                 progress: Callable[[str], None] | None = None):
        self.plant = plant
        self.nominal = nominal
        self.settings = settings
        self.watchdog = Watchdog(nominal, settings)
        self.records: list[Record] = []
        self.offsets = np.zeros(N_CYLINDERS)
        self.progress = progress
        self.sensors = np.asarray(plant.reset(), dtype=float)
        if self.sensors.shape != (N_SENSORS,):
            raise CommissioningError(f"the plant returned {self.sensors.shape} readings, "
                                     f"expected ({N_SENSORS},)", source="commission")
        self.held = False
        strokes = np.array([c.stroke_m for c in nominal.cylinders])
        self.stroke = strokes
        lo, hi = settings.stroke_window_m
        self.window = (np.full(N_CYLINDERS, lo), np.minimum(strokes, hi))
        self.full_window = (np.full(N_CYLINDERS, -1e-3), strokes + 1e-3)

    # ------------------------------------------------------------------ primitives

    def x(self, sensors: np.ndarray | None = None) -> np.ndarray:
        """Measured cylinder positions (offsets removed), shape (3,) or (M, 3)."""
        s = self.sensors if sensors is None else sensors
        x = positions_from_sensors(s, self.nominal, self.offsets)
        return x[0] if np.ndim(s) == 1 else x

    def safe_state(self) -> None:
        """Close every valve (and keep them closed for one chunk)."""
        zero = np.zeros(N_VALVE_INPUTS)
        try:
            n = max(1, round(self.settings.chunk_s / self.settings.dt_s))
            self.sensors = _hold_inputs(self.plant, zero, self.settings.dt_s, n,
                                        self.sensors)[-1]
        except Exception:  # the plant itself failing must not hide the first error
            pass

    def stop(self, message: str, *, where: str) -> CommissioningError:
        """Close every valve; the error that ends commissioning with the records so far."""
        self.safe_state()
        return CommissioningError(message, source=where, records=self.records)

    def hold(self, u6: np.ndarray, seconds: float, *, where: str,
             window: tuple[np.ndarray, np.ndarray] | None = None,
             until: Callable[[np.ndarray], bool] | None = None,
             chunk_s: float | None = None,
             rows_u: list[np.ndarray] | None = None,
             rows_s: list[np.ndarray] | None = None) -> np.ndarray:
        """Hold ``u6`` for up to ``seconds``, supervised chunk by chunk; readings (M, 9).

        ``until(rows)`` (readings of the whole hold so far) ends it early. Inputs and
        readings are appended to ``rows_u`` / ``rows_s`` when given (a record).
        """
        dt = self.settings.dt_s
        chunk = max(1, round((chunk_s or self.settings.chunk_s) / dt))
        total = max(1, round(seconds / dt))
        u6 = np.asarray(u6, dtype=float)
        win = self.window if window is None else window
        out: list[np.ndarray] = []
        done = 0
        while done < total:
            n = min(chunk, total - done)
            rows = _hold_inputs(self.plant, u6, dt, n, self.sensors)
            out.append(rows)
            if rows_u is not None and rows_s is not None:
                rows_u.append(np.repeat(u6[None, :], rows.shape[0], axis=0))
                rows_s.append(rows)
            done += rows.shape[0]
            self.sensors = rows[-1]
            self._supervise(rows, win, where)
            if until is not None and until(np.vstack(out)):
                break
        return np.vstack(out)

    def record(self, name: str, kind: str, segments: list[tuple[np.ndarray, float]], *,
               where: str, window: tuple[np.ndarray, np.ndarray] | None = None,
               meta: dict[str, Any] | None = None,
               until: Callable[[np.ndarray], bool] | None = None,
               chunk_s: float | None = None) -> Record:
        """Run ``(u6, seconds)`` segments back to back and store them as one record.

        ``until`` applies to the last segment only; ``chunk_s`` overrides the supervisor's
        chunk.
        """
        start = self.sensors.copy()
        rows_u: list[np.ndarray] = []
        rows_s: list[np.ndarray] = []
        try:
            for j, (u6, seconds) in enumerate(segments):
                self.hold(u6, seconds, where=where, window=window, rows_u=rows_u,
                          rows_s=rows_s, until=until if j == len(segments) - 1 else None,
                          chunk_s=chunk_s)
        finally:
            self._store(name, kind, start, rows_u, rows_s, meta)
        return self.records[-1]

    def _supervise(self, rows: np.ndarray, window: tuple[np.ndarray, np.ndarray],
                   where: str) -> None:
        # the watchdog on new readings (M, 9); a failed check closes every valve first
        try:
            self.watchdog.check(self.x(rows), rows[:, SENSOR_PRESSURE0:], window, where)
        except CommissioningError:
            self.safe_state()
            raise

    def _store(self, name: str, kind: str, start: np.ndarray, rows_u: list[np.ndarray],
               rows_s: list[np.ndarray], meta: dict[str, Any] | None) -> None:
        # what was played, also when a check stopped it: inputs, and readings from start
        if rows_u:
            rec = Record(name, kind, np.vstack(rows_u),
                         np.vstack((start[None, :], np.vstack(rows_s))), dict(meta or {}))
            rec.meta.setdefault("held", self.held)
            self.records.append(rec)

    def play(self, name: str, kind: str, inputs: Callable[[int], np.ndarray], n: int, *,
             where: str, meta: dict[str, Any] | None = None,
             until: Callable[[np.ndarray], bool] | None = None) -> Record:
        """Play ``inputs(k)`` for samples ``k = 0 .. n - 1`` (a new input every sample) and
        store it as one record; supervised chunk by chunk like :meth:`hold`, ``until``
        (readings so far) ends it early."""
        dt = self.settings.dt_s
        chunk = max(2, round(self.settings.chunk_s / dt))
        start = self.sensors.copy()
        rows_u: list[np.ndarray] = []
        rows_s: list[np.ndarray] = []
        try:
            k = 0
            while k < n:
                first = len(rows_s)
                for _ in range(min(chunk, n - k)):
                    u6 = np.asarray(inputs(k), dtype=float)
                    rows = _hold_inputs(self.plant, u6, dt, 1, self.sensors)
                    rows_u.append(np.repeat(u6[None, :], rows.shape[0], axis=0))
                    rows_s.append(rows)
                    self.sensors = rows[-1]
                    k += rows.shape[0]
                self._supervise(np.vstack(rows_s[first:]), self.window, where)
                if until is not None and until(np.vstack(rows_s)):
                    break
        finally:
            self._store(name, kind, start, rows_u, rows_s, meta)
        return self.records[-1]

    def coast_to_rest(self, *, where: str, what: str, samples: int = 100) -> None:
        """Valves closed (the safe state, after a record's end or a speed trip): the
        pistons coast to rest against the trapped air for ``samples`` samples, at first
        faster for a few ms while the pressures even out. Closing the valves is all a
        supervisor could do, so the coast is checked for positions only: a cylinder
        leaving its stroke stops commissioning (``what`` names the experiment)."""
        coast = _hold_inputs(self.plant, np.zeros(N_VALVE_INPUTS), self.settings.dt_s,
                             samples, self.sensors)
        self.sensors = coast[-1]
        xc = self.x(coast)
        out = np.any((xc < self.full_window[0]) | (xc > self.full_window[1]), axis=0)
        if np.any(out):
            raise self.stop(f"cylinder {int(np.argmax(out)) + 1} left its stroke after the "
                            f"{what}; valves closed", where=where)

    @contextmanager
    def dropped_if_too_fast(self, where: str, what: str) -> Iterator[None]:
        """A speed trip inside the block drops the record it made: kept, marked
        ``tripped``, and commissioning goes on (every other stop ends it)."""
        try:
            yield
        except CommissioningError as err:
            if err.check != "speed":
                raise
            self.records[-1].meta["tripped"] = str(err)
            self.say(f"{where}: {err.message}; {what} dropped")

    def start_slide(self, i: int, direction: int, end_margin_m: float, *,
                    where: str) -> Callable[[np.ndarray], bool]:
        """Move cylinder ``i`` 3 mm inside the stroke window's end it slides away from
        and balance its chambers; the ``until`` test that ends the slide
        ``end_margin_m`` (m) before the window's other end."""
        lo, hi = self.settings.stroke_window_m
        start = lo + 3e-3 if direction > 0 else hi - 3e-3
        end = hi - end_margin_m if direction > 0 else lo + end_margin_m
        self.move_to(np.where(np.arange(N_CYLINDERS) == i, start, self.x()), where=where)
        self.balance_chambers(i, where=where)

        def past(rows: np.ndarray) -> bool:
            return bool(direction * (self.x(rows[-1])[i] - end) >= 0.0)
        return past

    def set_hold(self, hold: bool) -> None:
        self.plant.hold_pistons(hold)
        self.held = hold

    def valves_for(self, cylinder: int, feed: float, vent: float, direction: int) -> np.ndarray:
        """Inputs that push ``cylinder`` in ``direction`` (+1: towards x = L): one chamber
        fed at ``feed``, the other vented at ``vent``; every other valve closed."""
        u = np.zeros(N_VALVE_INPUTS)
        a, b = 2 * cylinder, 2 * cylinder + 1
        if direction > 0:
            u[a], u[b] = feed, -vent
        else:
            u[a], u[b] = -vent, feed
        return u

    def move_to(self, targets: np.ndarray, *, where: str, tol_m: float = 4e-4,
                max_s: float = 6.0) -> None:
        """Bring the pistons to ``targets`` (m) with a slow proportional drive, then settle.

        A cylinder that is driven for more than 1.5 s and moves less than 0.3 mm is stuck:
        :class:`CommissioningError`. A move that trips the speed limit (a light piston
        jumping at breakaway under the drive) is not a measurement: the valves are closed,
        the pistons coast to rest, and the move starts again with half the drive, at most
        :data:`MOVE_RETRIES` times; a further trip stops commissioning.
        """
        u_max = self.settings.approach_input
        for attempt in range(MOVE_RETRIES + 1):
            try:
                self._drive_to(targets, where=where, tol_m=tol_m, max_s=max_s, u_max=u_max)
                return
            except CommissioningError as err:
                if err.check != "speed" or attempt == MOVE_RETRIES:
                    raise
                self.say(f"{where}: {err.message} while moving; the pistons coast to rest "
                         "and the move starts again with half the drive")
                self.coast_to_rest(where=where, what="move")
                u_max *= 0.5

    def _drive_to(self, targets: np.ndarray, *, where: str, tol_m: float, max_s: float,
                  u_max: float) -> None:
        # move_to's drive: per cylinder both valves at +-min(u_max, dz + 0.012 + 8 |e|)
        dz = max(v.dead_zone for v in self.nominal.valves)
        targets = np.asarray(targets, dtype=float)
        x_start = self.x().copy()
        driven = np.zeros(N_CYLINDERS)
        push = np.zeros(N_CYLINDERS)  # largest force towards the target so far, N
        t = 0.0
        calm = 0
        while t < max_s:
            e = targets - self.x()
            u = np.zeros(N_VALVE_INPUTS)
            for i in range(N_CYLINDERS):
                if abs(e[i]) > tol_m:
                    g = math.copysign(min(u_max, dz + 0.012 + 8.0 * abs(e[i])), e[i])
                    u[2 * i], u[2 * i + 1] = g, -g
                    driven[i] += self.settings.chunk_s
            if not np.any(u):
                calm += 1
                if calm >= 3:
                    break
            else:
                calm = 0
            self.hold(u, self.settings.chunk_s, where=where, window=self.full_window)
            moved = np.abs(self.x() - x_start)
            f = pneumatic_force(self.sensors[SENSOR_PRESSURE0:], self.nominal)
            push = np.maximum(push, np.sign(targets - x_start) * f)
            for i in range(N_CYLINDERS):
                # stuck: pushed hard (the stop force) towards a far target, and not moving
                if (driven[i] > 1.5 and moved[i] < 3e-4 and abs(targets[i] - self.x()[i]) > 2e-3
                        and push[i] >= self.settings.stop_force_n):
                    raise self.stop(
                        f"cylinder {i + 1} does not move: driven towards "
                        f"{targets[i] * 1e3:.1f} mm for {driven[i]:.1f} s, moved "
                        f"{moved[i] * 1e3:.2f} mm under {push[i]:.1f} N (stuck piston or "
                        "blocked rod); valves closed", where=where)
            t += self.settings.chunk_s
        self.hold(np.zeros(N_VALVE_INPUTS), 0.1, where=where, window=self.full_window)

    def to_mid_pressure(self, *, where: str, max_s: float = 1.0) -> None:
        """Pistons held: chamber B to the middle of ``[p_0, p_S]``, chamber A to the pressure
        that balances it (within 5 kPa), so that releasing the pistons does not throw them."""
        pn = self.nominal.pneumatics
        mid = 0.5 * (pn.supply_pressure_pa + pn.ambient_pressure_pa)
        # B at mid-range, A where the pneumatic force is zero: A_A p_A - A_B p_B
        # - p_0 (A_A - A_B) = 0 (a released piston is then not thrown)
        target = np.full(2 * N_CYLINDERS, mid)
        for i, c in enumerate(self.nominal.cylinders):
            target[2 * i] = (c.area_b_m2 * mid + pn.ambient_pressure_pa
                             * (c.area_a_m2 - c.area_b_m2)) / c.area_a_m2
        t = 0.0
        while t < max_s:
            e = target - self.sensors[SENSOR_PRESSURE0:]
            if np.all(np.abs(e) < 5e3):
                break
            u = np.where(np.abs(e) < 5e3, 0.0, np.sign(e) * 0.12)
            self.hold(u, 2 * self.settings.dt_s, where=where, window=self.full_window)
            t += 2 * self.settings.dt_s
        self.hold(np.zeros(N_VALVE_INPUTS), 0.01, where=where, window=self.full_window)

    def balance_chambers(self, cylinder: int, *, where: str) -> None:
        """Pistons held: chamber B of ``cylinder`` at supply, chamber A at the pressure that
        balances it (``A_A p_A - A_B p_B - p_0 (A_A - A_B) = 0``), then released.

        The start of a meter-out sweep: the vented chamber starts full, the force starts
        near zero, the piston starts smoothly (no surge).
        """
        i = cylinder
        c = self.nominal.cylinders[i]
        p0 = self.nominal.pneumatics.ambient_pressure_pa
        self.set_hold(True)
        u = np.zeros(N_VALVE_INPUTS)
        u[2 * i] = u[2 * i + 1] = 1.0
        self.hold(u, 0.3, where=where)
        pa = SENSOR_PRESSURE0 + 2 * i
        for _ in range(200):
            p_bal = (c.area_b_m2 * self.sensors[pa + 1] + p0 * (c.area_a_m2 - c.area_b_m2)
                     ) / c.area_a_m2
            if self.sensors[pa] <= p_bal:
                break
            u = np.zeros(N_VALVE_INPUTS)
            u[2 * i], u[2 * i + 1] = -0.1, 1.0
            self.hold(u, 2 * self.settings.dt_s, where=where)
        self.set_hold(False)

    def say(self, text: str) -> None:
        if self.progress is not None:
            self.progress(text)


# ----------------------------------------------------------------------------- experiments


def exp_supply(s: Session) -> None:
    """Pistons held; vent every chamber, then feed every chamber fully (supply check)."""
    pn = s.nominal.pneumatics
    s.set_hold(True)
    rec = s.record("supply", "supply", [(np.full(N_VALVE_INPUTS, -1.0), 0.2),
                                        (np.full(N_VALVE_INPUTS, 1.0), 0.4)],
                   where="commission: supply check", window=s.full_window)
    plateau = np.median(rec.sensors[-50:, SENSOR_PRESSURE0:], axis=0)
    need = pn.ambient_pressure_pa + 0.5 * (pn.supply_pressure_pa - pn.ambient_pressure_pa)
    s.to_mid_pressure(where="commission: supply check")
    s.set_hold(False)
    if np.any(plateau < need):
        low = int(np.argmin(plateau))
        raise s.stop(
            f"chamber {low // 2 + 1}{'AB'[low % 2]} reached only {plateau[low] / 1e5:.2f} bar "
            f"with its valve fully open to supply (nominal supply "
            f"{pn.supply_pressure_pa / 1e5:.2f} bar abs): supply off or valve broken",
            where="commission: supply check")
    s.hold(np.zeros(N_VALVE_INPUTS), 0.2, where="commission: supply check",
           window=s.full_window)


def _settled(s: Session, cylinder: int, seconds: float) -> Callable[[np.ndarray], bool]:
    n = max(2, round(seconds / s.settings.dt_s))

    def test(rows: np.ndarray) -> bool:
        if rows.shape[0] < n:
            return False
        x = s.x(rows[-n:])[:, cylinder]
        return bool(np.ptp(x) < 2e-5)
    return test


def exp_zero(s: Session) -> None:
    """Each cylinder against its A-side stop, then its B-side stop, with a limited force."""
    st = s.settings
    force_lim = st.stop_force_n
    for i in st.cylinders:
        for direction, name in ((-1, "a"), (1, "b")):
            where = f"commission: zero check, cylinder {i + 1}, {name.upper()}-side stop"
            s.say(where)
            rows_u: list[np.ndarray] = []
            rows_s: list[np.ndarray] = []
            start = s.sensors.copy()
            feed = st.approach_input
            t = 0.0
            x0 = s.x()[i]
            still = 0.0
            try:
                while t < 4.0:
                    f = pneumatic_force(s.sensors[SENSOR_PRESSURE0:], s.nominal)[i]
                    if direction * f >= force_lim:
                        feed = 0.0
                    u = s.valves_for(i, feed, 1.0 if feed == 0.0 else st.approach_input,
                                     direction)
                    rows = s.hold(u, st.chunk_s, where=where, window=s.full_window,
                                  rows_u=rows_u, rows_s=rows_s)
                    t += st.chunk_s
                    x = s.x(rows)[:, i]
                    still = still + st.chunk_s if np.ptp(x) < 2e-5 else 0.0
                    if feed == 0.0 and still >= 0.15:
                        stop_x = 0.0 if direction < 0 else s.stroke[i]
                        if abs(s.x()[i] - stop_x) > 2e-3:
                            raise s.stop(
                                f"cylinder {i + 1} does not move to its {name.upper()}-side "
                                f"stop: held at {s.x()[i] * 1e3:.2f} mm by "
                                f"{abs(f):.1f} N (stuck piston or an obstruction); valves "
                                "closed", where=where)
                        break
                    if t > 1.5 and abs(s.x()[i] - x0) < 3e-4 and (
                            (direction < 0 and x0 > 2e-3) or (direction > 0
                            and x0 < s.stroke[i] - 2e-3)):
                        raise s.stop(
                            f"cylinder {i + 1} does not move: driven towards its "
                            f"{name.upper()}-side stop for {t:.1f} s, moved "
                            f"{abs(s.x()[i] - x0) * 1e3:.2f} mm (stuck piston, blocked rod "
                            "or no air); valves closed", where=where)
                else:
                    raise s.stop(
                        f"cylinder {i + 1} did not come to rest against its stop within 4 s",
                        where=where)
            finally:
                if rows_u:
                    s.records.append(Record(
                        f"zero_c{i + 1}_{name}", "zero", np.vstack(rows_u),
                        np.vstack((start[None, :], np.vstack(rows_s))),
                        {"cylinder": i, "stop": name, "direction": direction}))
            # back off from the stop to the middle before the next one
            s.move_to(np.where(np.arange(N_CYLINDERS) == i, 0.5 * s.stroke, s.x()),
                      where=where)


def exp_blocked(s: Session) -> None:
    """Held at each position: vent, charge fully, discharge fully (all chambers at once)."""
    st = s.settings
    for j, x_hold in enumerate(st.hold_positions_m):
        where = f"commission: blocked-piston charge/discharge at {x_hold * 1e3:.0f} mm"
        s.say(where)
        target = np.full(N_CYLINDERS, x_hold)
        s.move_to(target, where=where)
        s.set_hold(True)
        s.hold(np.full(N_VALVE_INPUTS, -1.0), 0.2, where=where, window=s.full_window)
        s.record(f"blocked_{j}", "blocked",
                 [(np.full(N_VALVE_INPUTS, 1.0), st.charge_s),
                  (np.full(N_VALVE_INPUTS, -1.0), st.charge_s)],
                 where=where, window=s.full_window,
                 meta={"position_index": j, "switch_sample": round(st.charge_s / st.dt_s)})
        s.to_mid_pressure(where=where)
        s.set_hold(False)
        s.hold(np.zeros(N_VALVE_INPUTS), 0.1, where=where, window=s.full_window)


def exp_sweep(s: Session) -> None:
    """Meter-out sweeps at several speeds, both directions, one cylinder at a time."""
    st = s.settings
    # Every cylinder to mid-stroke first: an idle one, valves closed, creeps under its
    # load and the chambers' leakage (2.3 mm during two cylinders' sweeps, seen on a twin),
    # and the blocked experiment leaves them 2 mm inside the window's end.
    s.move_to(0.5 * np.asarray(s.stroke), where="commission: friction sweep, start")
    for i in st.cylinders:
        for k, vent in enumerate(st.sweep_vent_inputs):
            for direction in (1, -1):
                where = (f"commission: friction sweep, cylinder {i + 1}, "
                         f"{'+' if direction > 0 else '-'} direction, vent input {vent:g}")
                s.say(where)
                past = s.start_slide(i, direction, 1.0e-3, where=where)
                # A slow sweep that stick-slips can slip faster than the limit: the
                # supervisor closed the valves; that speed is dropped, the record (kept,
                # marked) is not used for the fit beyond its steady windows.
                with s.dropped_if_too_fast(where, "sweep"):
                    s.record(f"sweep_c{i + 1}_{'p' if direction > 0 else 'n'}{k}", "sweep",
                             [(s.valves_for(i, 1.0, vent, direction), st.sweep_max_s)],
                             where=where, until=past,
                             meta={"cylinder": i, "direction": direction,
                                   "vent_input": vent})
                if s.records[-1].meta.get("tripped"):
                    s.coast_to_rest(where=where, what="sweep")
                s.hold(np.zeros(N_VALVE_INPUTS), 0.05, where=where, window=s.full_window)
        # back to mid-stroke, so that an idle cylinder never creeps out of the window
        s.move_to(np.where(np.arange(N_CYLINDERS) == i, 0.5 * s.stroke[i], s.x()),
                  where=f"commission: friction sweep, cylinder {i + 1}")


def _force_ramp(s: Session, i: int, direction: int, f_start: float
                ) -> Callable[[float], np.ndarray]:
    """Valve inputs that make cylinder ``i``'s pneumatic force (towards ``direction``)
    follow ``f_start + rate t``, capped at the force limit: the driving chamber is fed
    (or, above the ramp, vented) in proportion to the force error, just past the dead
    zone; the other chamber stays closed (its trapped air stops a jump) unless the driving
    one has reached the supply pressure."""
    st = s.settings
    dz = s.nominal.valves[2 * i].dead_zone
    k = 2 * i if direction > 0 else 2 * i + 1
    other = 2 * i + 1 if direction > 0 else 2 * i
    p_full = s.nominal.pneumatics.supply_pressure_pa - 2.0e4

    def inputs(t: float) -> np.ndarray:
        f = direction * pneumatic_force(s.sensors[SENSOR_PRESSURE0:], s.nominal)[i]
        ref = min(f_start + st.breakaway_rate_n_s * t, st.breakaway_max_force_n)
        e = ref - f
        u = np.zeros(N_VALVE_INPUTS)
        if abs(e) > 0.02:
            u[k] = math.copysign(min(st.approach_input, dz + 0.004 + 0.01 * abs(e)), e)
            if e > 0 and s.sensors[SENSOR_PRESSURE0 + k] > p_full:
                # the driving chamber is at supply: go on by venting the other one
                u[other] = -u[k]
        return u
    return inputs


def exp_breakaway(s: Session) -> None:
    """From rest at mid-stroke, a slow force ramp on one chamber until the piston breaks away.

    The pneumatic force follows a ramp of :attr:`CommissionSettings.breakaway_rate_n_s`
    (closed loop on the measured pressures, :func:`_force_ramp`), capped at
    :attr:`CommissionSettings.breakaway_max_force_n`: slow enough that the piston breaks
    away close to ``F_S`` whatever the rig's valves and volumes (an open valve's ramp
    rate would depend on both, and a fast ramp breaks away well below ``F_S``). The
    record ends once the piston has moved :attr:`CommissionSettings.breakaway_stop_m`,
    read every 2 ms. A light piston with a large stiction excess ``F_S - F_C`` jumps at
    breakaway, faster than the speed limit within a few ms: the supervisor trips and
    closes every valve (the trapped air stops the piston). That trip, once the piston has
    broken away, is the expected end of this experiment: the record is kept, marked, and
    commissioning goes on. A trip before the breakaway, or a piston that leaves the
    window, still stops commissioning.
    """
    st = s.settings
    chunk = 2
    for i in st.cylinders:
        for direction in (1, -1):
            where = (f"commission: breakaway, cylinder {i + 1}, "
                     f"{'+' if direction > 0 else '-'} direction")
            s.say(where)
            s.move_to(np.where(np.arange(N_CYLINDERS) == i, 0.5 * s.stroke[i], s.x()),
                      where=where)
            # Chambers to mid-range at zero force (pistons held), so that the driving
            # chamber has room to rise by half the supply range whatever move_to left.
            s.set_hold(True)
            s.to_mid_pressure(where=where)
            s.set_hold(False)
            s.hold(np.zeros(N_VALVE_INPUTS), 0.2, where=where)
            x0 = s.x()[i]
            f0 = direction * pneumatic_force(s.sensors[SENSOR_PRESSURE0:], s.nominal)[i]
            inputs = _force_ramp(s, i, direction, f0)
            rows_u: list[np.ndarray] = []
            rows_s: list[np.ndarray] = []
            start = s.sensors.copy()
            name = f"breakaway_c{i + 1}_{'p' if direction > 0 else 'n'}"
            meta: dict[str, Any] = {"cylinder": i, "direction": direction,
                                    "rate_n_s": st.breakaway_rate_n_s}
            t = 0.0
            tripped: CommissioningError | None = None
            try:
                try:
                    while t < st.breakaway_max_s:
                        s.hold(inputs(t), chunk * st.dt_s, where=where,
                               chunk_s=chunk * st.dt_s, rows_u=rows_u, rows_s=rows_s)
                        t += chunk * st.dt_s
                        if abs(s.x()[i] - x0) >= st.breakaway_stop_m:
                            break
                except CommissioningError as err:
                    if err.check != "speed":
                        raise
                    tripped = err
                # Valves closed (the safe state); the jump that follows, the piston coasting
                # against the trapped air, is recorded for 50 ms without the speed check
                # (closing the valves is all it could do); positions still checked.
                coast = _hold_inputs(s.plant, np.zeros(N_VALVE_INPUTS), st.dt_s, 50,
                                     s.sensors)
                rows_u.append(np.zeros((coast.shape[0], N_VALVE_INPUTS)))
                rows_s.append(coast)
                s.sensors = coast[-1]
                xc = s.x(coast)
                if np.any((xc < s.full_window[0]) | (xc > s.full_window[1])):
                    raise s.stop(f"cylinder {i + 1} left its stroke after the breakaway; "
                                 "valves closed", where=where)
                if tripped is not None:
                    if direction * (s.x()[i] - x0) < st.breakaway_move_m:
                        raise s.stop(f"{tripped.message} before breaking away in the "
                                     "ramp's direction", where=where)
                    meta["tripped"] = str(tripped)
                    s.say(f"{where}: breakaway jump, {tripped.message}; record kept")
            finally:
                if rows_u:
                    s.records.append(Record(name, "breakaway", np.vstack(rows_u),
                                            np.vstack((start[None, :], np.vstack(rows_s))),
                                            meta))
            if np.max(np.abs(s.x(np.vstack(rows_s))[:, i] - x0)) < st.breakaway_move_m:
                raise s.stop(
                    f"cylinder {i + 1} did not break away under a force ramp to "
                    f"{st.breakaway_max_force_n:.0f} N in {t:.1f} s (stuck piston or no "
                    "air); valves closed", where=where)
            s.hold(np.zeros(N_VALVE_INPUTS), 0.1, where=where)


def exp_step(s: Session) -> None:
    """Pressure-difference steps while sliding: a meter-out sweep, then a short full
    opening of the vent valve (the force steps up), then the sweep's vent input again."""
    st = s.settings
    lo, hi = st.stroke_window_m
    for i in st.cylinders:
        for (k, slide), direction in itertools.product(enumerate(st.step_vent_inputs),
                                                       (1, -1)):
            where = (f"commission: pressure step, cylinder {i + 1}, "
                     f"{'+' if direction > 0 else '-'} direction, sliding vent input "
                     f"{slide:g}")
            s.say(where)
            start = lo + 3e-3 if direction > 0 else hi - 3e-3
            s.move_to(np.where(np.arange(N_CYLINDERS) == i, start, s.x()), where=where)
            pulse_input = st.step_input
            for attempt in range(3):
                n_before = len(s.records)
                try:
                    if attempt:
                        s.move_to(np.where(np.arange(N_CYLINDERS) == i, start, s.x()),
                                  where=where)
                    s.balance_chambers(i, where=where)
                    base = s.valves_for(i, 1.0, slide, direction)
                    pulse = s.valves_for(i, 1.0, pulse_input, direction)
                    # the faster slide gets a shorter lead: the same travel before the step
                    lead = st.step_lead_s * min(st.step_vent_inputs) / slide
                    s.record(f"step_c{i + 1}_{'p' if direction > 0 else 'n'}{k}", "step",
                             [(base, lead), (pulse, st.step_on_s),
                              (base, st.step_record_s)],
                             where=where, meta={"cylinder": i, "direction": direction,
                                                "vent_input": pulse_input,
                                                "slide_vent_input": slide,
                                                "step_sample": round(lead / st.dt_s)})
                    break
                except CommissioningError as err:
                    if err.check != "speed":
                        raise
                    if len(s.records) > n_before:
                        s.records[-1].meta["tripped"] = str(err)
                        s.records[-1].kind = "step_tripped"
                    # the supervisor closed the valves at the limit: a light piston is
                    # still faster than it for a few ms
                    s.coast_to_rest(where=where, what="pressure step")
                    if attempt == 2:
                        # Still too fast: this direction gives no step; the record stays
                        # (marked) and the mass is fitted from the other direction.
                        s.say(f"{where}: {err.message}; step dropped")
                        break
                    # Too fast for the limit (a light or free-running piston): the
                    # supervisor closed the valves; the step is repeated smaller.
                    pulse_input = slide + 0.5 * (pulse_input - slide)
                    s.say(f"{where}: {err.message}; repeated with vent input "
                          f"{pulse_input:.3f}")
            s.hold(np.zeros(N_VALVE_INPUTS), 0.05, where=where, window=s.full_window)
        s.move_to(np.where(np.arange(N_CYLINDERS) == i, 0.5 * s.stroke[i], s.x()),
                  where=f"commission: pressure step, cylinder {i + 1}")


def slide_speeds(records: list[Record], nominal: RigParams, offsets: np.ndarray,
                 cylinder: int, direction: int, dt: float) -> np.ndarray:
    """Rows ``(vent input, speed m/s)`` of the meter-out slides of one cylinder and
    direction measured so far: the second half of every untripped sweep, and the lead of
    every step before its pulse."""
    rows = []
    for r in records:
        if r.meta.get("tripped") or int(r.meta.get("cylinder", -1)) != cylinder \
                or int(r.meta.get("direction", 0)) != direction:
            continue
        x = positions_from_sensors(r.sensors, nominal, offsets)[:, cylinder]
        if r.kind == "sweep":
            a, b, u = x.shape[0] // 2, x.shape[0] - 1, float(r.meta["vent_input"])
        elif r.kind == "step":
            b = int(r.meta["step_sample"])
            a, u = b - b // 3, float(r.meta["slide_vent_input"])
        else:
            continue
        if b - a >= 20:
            rows.append((u, direction * (x[b] - x[a]) / ((b - a) * dt)))
    return np.array(rows).reshape(-1, 2)


def vent_for_speed(points: np.ndarray, speed: float, default: float) -> float:
    """The vent input that slides at ``speed`` (m/s): interpolated in the measured
    ``(input, speed)`` rows (speed made non-decreasing in the input), extrapolated from
    the two fastest, within ``[min input / 2, 0.3]``; ``default`` without two rows."""
    pts = points[np.argsort(points[:, 0])] if points.size else points
    if pts.shape[0] < 2:
        return default
    u, v = pts[:, 0], np.maximum.accumulate(pts[:, 1])
    if speed <= v[-1] and v[-1] > v[0]:
        out = float(np.interp(speed, v, u))
    else:
        slope = (v[-1] - v[-2]) / max(u[-1] - u[-2], 1e-9)
        out = float(u[-1] + (speed - v[-1]) / slope) if slope > 0 else default
    return float(min(max(out, 0.5 * u[0]), 0.3))


def exp_oscillation(s: Session) -> None:
    """A meter-out slide with the vent input modulated by a sum of sines, both directions.

    The slide's vent input is the one that slid this cylinder at
    :attr:`CommissionSettings.oscillation_speed_m_s` in its own sweeps and steps
    (:func:`vent_for_speed`), so the speed stays well above the Stribeck velocity and,
    with the modulation's speed swing, never near zero: the friction stays on its smooth
    sliding branch ``F_C + sigma_2 v``. After :attr:`CommissionSettings.oscillation_lead_s`
    the vent input follows
    ``u_v + sum_j a_j sin(2 pi f_j t)`` (``a_j``
    :attr:`CommissionSettings.oscillation_amplitudes`; at its peaks the vent valve briefly
    feeds): at each ``f_j`` the force and the position oscillate, and their
    ratio gives the mass (:func:`tumourmimic.commission.calibrate.fit_mass_oscillation`).
    The record ends 2 mm before the stroke window's end, where every valve closes and the
    piston coasts to rest (100 ms, positions checked). A speed trip drops the record
    (kept, marked) like a sweep's.
    """
    st = s.settings
    freqs = np.asarray(st.oscillation_freqs_hz, dtype=float)
    amps = np.asarray(st.oscillation_amplitudes, dtype=float)
    lead = round(st.oscillation_lead_s / st.dt_s)
    feed0 = max(v.dead_zone for v in s.nominal.valves) + 0.02
    for i in st.cylinders:
        for direction in (1, -1):
            pts = slide_speeds(s.records, s.nominal, s.offsets, i, direction, st.dt_s)
            vent = vent_for_speed(pts, st.oscillation_speed_m_s, max(st.step_vent_inputs))
            where = (f"commission: oscillation, cylinder {i + 1}, "
                     f"{'+' if direction > 0 else '-'} direction, vent input {vent:.3f}")
            s.say(where)
            past = s.start_slide(i, direction, 2.0e-3, where=where)

            def inputs(k: int, i: int = i, direction: int = direction, vent: float = vent
                       ) -> np.ndarray:
                t = (k - lead) * st.dt_s
                mod = float(amps @ np.sin(2 * math.pi * freqs * t)) if k >= lead else 0.0
                # The feeding valve opens over the first half of the lead: a full opening
                # from rest raises the force so fast that it overshoots F_S well before
                # the piston answers, and a lightly damped piston surges past the limit.
                feed = min(1.0, feed0 + (1.0 - feed0) * k / max(1, lead // 2))
                return s.valves_for(i, feed, vent + mod, direction)

            with s.dropped_if_too_fast(where, "record"):
                s.play(f"oscillation_c{i + 1}_{'p' if direction > 0 else 'n'}", "oscillation",
                       inputs, round(st.oscillation_max_s / st.dt_s), where=where, until=past,
                       meta={"cylinder": i, "direction": direction, "vent_input": vent,
                             "amplitudes": [float(a) for a in amps],
                             "freqs_hz": [float(f) for f in freqs],
                             "modulation_sample": lead})
            s.coast_to_rest(where=where, what="oscillation")
            s.hold(np.zeros(N_VALVE_INPUTS), 0.05, where=where, window=s.full_window)
        s.move_to(np.where(np.arange(N_CYLINDERS) == i, 0.5 * s.stroke[i], s.x()),
                  where=f"commission: oscillation, cylinder {i + 1}")


_EXPERIMENT_FUNCS = {"supply": exp_supply, "zero": exp_zero, "blocked": exp_blocked,
                     "sweep": exp_sweep, "breakaway": exp_breakaway, "step": exp_step,
                     "oscillation": exp_oscillation}


def run_commissioning(plant: Plant, nominal: RigParams,
                      settings: CommissionSettings | None = None, *,
                      progress: Callable[[str], None] | None = None) -> list[Record]:
    """Run the experiments of ``settings.experiments`` in the documented order.

    Returns
    -------
    list of Record

    Raises
    ------
    CommissioningError
        The rig is broken or a limit tripped; ``.records`` holds every record taken.
    """
    settings = settings or CommissionSettings()
    unknown = [e for e in settings.experiments if e not in EXPERIMENTS]
    if unknown:
        raise CommissioningError(f"unknown experiment(s) {', '.join(unknown)}; allowed: "
                                 f"{', '.join(EXPERIMENTS)}", source="commission")
    s = Session(plant, nominal, settings, progress)
    for name in EXPERIMENTS:
        if name not in settings.experiments:
            continue
        try:
            _EXPERIMENT_FUNCS[name](s)
        except CommissioningError as err:
            err.records = s.records
            raise
        if name == "zero":
            s.offsets = zero_offsets(s.records, nominal)
    return s.records


def zero_offsets(records: list[Record], nominal: RigParams) -> np.ndarray:
    """Zero offsets of the cylinder positions (m, shape (3,)) from the ``zero`` records.

    At rest against the A-side stop the true position is ``-F / k_stop`` (the stop yields
    under the pushing force ``F``, nominal stiffness); the reading minus that is the offset.
    A cylinder without a record gets 0.
    """
    out = np.zeros(N_CYLINDERS)
    for rec in records:
        if rec.kind != "zero" or rec.meta.get("stop") != "a":
            continue
        i = int(rec.meta["cylinder"])
        tail = rec.sensors[-100:]
        x = positions_from_sensors(tail, nominal)[:, i]
        f = pneumatic_force(tail[:, SENSOR_PRESSURE0:], nominal)[:, i]
        k_stop = nominal.cylinders[i].end_stop_stiffness_n_m
        out[i] = float(np.mean(x) - np.mean(f) / k_stop)
    return out


__all__ = [
    "EXPERIMENTS",
    "CommissionSettings",
    "CommissioningError",
    "Record",
    "Session",
    "Watchdog",
    "cylinder_positions_from_sensors",
    "pneumatic_force",
    "positions_from_sensors",
    "run_commissioning",
    "slide_speeds",
    "vent_for_speed",
    "zero_offsets",
]
