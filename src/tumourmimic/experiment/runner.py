"""A whole run: motion -> inverse kinematics -> [ILC] -> controller <-> twin -> metrics.

:func:`run_experiment` is what ``tumourmimic run`` does, without the printing and files:

1. the twin's true rig is drawn from the nominal one
   (:func:`~tumourmimic.rig.mismatch.apply_mismatch`); the controller only ever gets the
   nominal rig and the sensor readings;
2. the valves are identified on the twin (blocked-piston experiment), unless a valve map
   is given, as on a real rig's commissioning;
3. the end-effector reference of the run (:class:`~tumourmimic.experiment.schedule.Schedule`)
   is checked against the rig's limits, then mapped to cylinder space (MODEL.md eq. (3)
   and its derivatives);
4. lead-in, trials and lead-out run as ONE continuous closed loop (the rig never stops
   between periods); between trials the ILC, if on, computes the next correction from
   the measured cylinder positions;
5. every trial is judged on the twin's TRUE end-effector position against the reference.

Safety: every cylinder-space reference chunk, the ILC-corrected ``x_d``
included, passes :func:`guard_reference` before the controller sees it (strokes with
:data:`GUARD_STROKE_MARGIN_M`, speed and valve-flow limits; clipped, with an event); the
ILC correction is bounded (:func:`_bounded_guard`: ``|Delta| <= ILC_MAX_ABS_M``,
``|Delta'| <= ILC_MAX_RATE_M_S``). The safety supervisor
(:mod:`tumourmimic.control.supervisor`) runs in the loop; faults from
``RunSettings.faults`` are injected into the twin (:mod:`tumourmimic.twin.faults`). A trip
ends the run: the closed loop holds the safe state for its hold time, the interrupted
piece is kept (marked incomplete), the trials done keep their metrics and
``RunResult.summary()["fault"]`` says what was injected and detected, when.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from tumourmimic.control.parameters import ControllerParams, load_controller_params
from tumourmimic.control.supervisor import SAFE_STATE
from tumourmimic.control.valve_map import ValveMap
from tumourmimic.errors import InfeasibleMotionError
from tumourmimic.experiment.choices import check_choices
from tumourmimic.experiment.closed_loop import (
    DEFAULT_HOLD_S,
    ClosedLoop,
    ClosedLoopResult,
    identify_on_twin,
    make_controller,
)
from tumourmimic.experiment.hooks import (
    DEFAULT_CHUNK_S,
    ESTOP,
    STOP,
    Chunk,
    ChunkHook,
    check_action,
)
from tumourmimic.experiment.schedule import REPLAY_RAMP_S, Piece, Schedule
from tumourmimic.flags import leibniz, step
from tumourmimic.learning.guard import GuardSettings
from tumourmimic.learning.session import ILCLearner, ILCSettings
from tumourmimic.motion import FeasibilityLimits, Motion, MotionSamples, check_feasibility
from tumourmimic.report.metrics import (
    REPEATABLE_TRIALS,
    TrackingMetrics,
    repeatable_rms_mm,
    tracking_metrics,
)
from tumourmimic.report.valve_activity import budget_check, valve_activity
from tumourmimic.rig import kinematics
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch
from tumourmimic.rig.params import N_CYLINDERS, RigParams
from tumourmimic.twin.faults import DEFAULT_DELAY_AFTER_LEAD_S, FaultSpec

#: Units and descriptions of the recorded time series (HDF5 attributes).
SERIES_UNITS: dict[str, tuple[str, str]] = {
    "t": ("s", "time from the start of the run"),
    "scored": ("1", "sample counts for the metrics"),
    "r_ref": ("m", "reference end effector (LR, AP, CC) from home"),
    "r_true": ("m", "true end effector (twin state)"),
    "r_meas": ("m", "end effector from the sensor readings"),
    "x_ref": ("m", "reference cylinder positions (1, 2, 3)"),
    "x_d": ("m", "desired cylinder positions sent to the controller (reference + ILC)"),
    "x_true": ("m", "true cylinder positions"),
    "x_meas": ("m", "measured cylinder positions"),
    "p_true": ("Pa", "true chamber pressures, absolute (1A, 1B, 2A, 2B, 3A, 3B)"),
    "p_meas": ("Pa", "measured chamber pressures, absolute"),
    "p_des": ("Pa", "desired chamber pressures of the controller, absolute"),
    "u": ("1", "valve inputs in [-1, 1] (1A, 1B, 2A, 2B, 3A, 3B)"),
    "f_u_hat": ("N", "estimated lumped disturbance force per cylinder"),
    "v_true": ("m/s", "true piston velocities"),
}

#: Final reference guard: x_d keeps this far from both end stops, m.
GUARD_STROKE_MARGIN_M = 1.0e-3
#: Bounds on the ILC correction: |Delta| (m) and |Delta'| (m/s).
ILC_MAX_ABS_M = 1.0e-3
ILC_MAX_RATE_M_S = 0.02


@dataclass(frozen=True)
class RunSettings:
    """Everything about a run except the motion and the nominal rig.

    Attributes
    ----------
    controller : "cascaded" or "pid"
    ilc : "off", "heuristic" or "norm-optimal"
    trials : number of trials (periods or replays)
    seed : seeds the parameter mismatch, the sensor noise and an irregular motion
    sensor_noise : sensor noise on
    mismatch : ranges of the twin's parameter mismatch
    controller_params : controller settings (the shipped ``controller.toml`` when None)
    ilc_settings : ILC settings; ``algorithm`` and ``periodic`` are set by the run
    valve_map : identified valve map; identified on the twin when None
    start_s, duration_s : segment of a non-periodic motion, s
    learned_flag : a stored correction flag (4, N, 3) to start from
    record : keep the time series (for files and plots)
    faults : faults injected into the twin; an onset of None means
        :data:`~tumourmimic.twin.faults.DEFAULT_DELAY_AFTER_LEAD_S` after the lead-in
    supervise : run the safety supervisor (a trip ends the run)
    allow_late_faults : accept faults whose onset is at or after the end of the last
        scored sample (in the unscored lead-out, or after the end of the run, where they
        never fire and are reported "not injected"); refused otherwise
    controller_rig : the controller's (and the valve inverse's) nominal rig when it is not
        the rig the twin is drawn from (``run --nominal-rig``, e.g. a calibrated rig)
    """

    controller: str = "cascaded"
    ilc: str = "off"
    trials: int = 3
    seed: int = 0
    sensor_noise: bool = True
    mismatch: ParameterMismatch = field(default_factory=ParameterMismatch)
    controller_params: ControllerParams | None = None
    ilc_settings: ILCSettings | None = None
    valve_map: ValveMap | None = None
    start_s: float = 0.0
    duration_s: float | None = None
    controller_rig: RigParams | None = None
    learned_flag: np.ndarray | None = None
    record: bool = True
    faults: tuple[FaultSpec, ...] = ()
    supervise: bool = True
    allow_late_faults: bool = False

    def __post_init__(self) -> None:
        check_choices(self.controller, self.ilc)


@dataclass
class TrialResult:
    """One trial: its metrics (true state) and, if recorded, its time series."""

    trial: int
    metrics: TrackingMetrics
    series: dict[str, np.ndarray] | None
    valve_activity: dict[str, float] | None = None


@dataclass
class RunResult:
    """What a run produced."""

    settings: RunSettings
    schedule: Schedule
    nominal: RigParams
    true_rig: RigParams
    trials: list[TrialResult]
    unscored: list[dict[str, np.ndarray]]
    ilc_summary: dict[str, Any] | None
    events: list[dict[str, Any]]
    simulated_s: float
    wall_s: float
    identification_s: float
    learner: ILCLearner | None = None
    faults: tuple[FaultSpec, ...] = ()
    trip: dict[str, Any] | None = None
    interrupted: dict[str, Any] | None = None
    stop_hit_speed_m_s: float | None = None
    guard_events: list[dict[str, Any]] = field(default_factory=list)
    repeatable: dict[str, Any] | None = None
    #: Summary entries of a remote plant (``realtime``, its ``error_basis``).
    plant_report: dict[str, Any] | None = None
    #: A stop or e-stop the chunk hook asked for (see :mod:`tumourmimic.experiment.hooks`):
    #: ``{"action", "t_s", "piece", "trial", "trials_done", "trials_requested", "reason"}``;
    #: ``reason`` is None, for the caller to fill in (the CLI writes the signal's name).
    stop: dict[str, Any] | None = None

    @property
    def complete(self) -> bool:
        """True when every requested trial and the lead-out ran (no trip, stop or e-stop cut
        the run short)."""
        return (self.trip is None and self.interrupted is None
                and len(self.trials) == self.settings.trials)

    @property
    def ended_by_fault(self) -> bool:
        """True when the supervisor detected a fault and ended the run."""
        return self.trip is not None

    def fault_summary(self) -> dict[str, Any] | None:
        """``summary()["fault"]``: injected faults, the detection, delay, safe state.

        None when no fault was injected and none detected.
        """
        if not self.faults and self.trip is None:
            return None
        fired = [self.fault_fired(f) for f in self.faults]
        onsets = [f.time_s for f, on in zip(self.faults, fired, strict=True)
                  if on and f.time_s is not None]
        delay = None
        if self.trip is not None and onsets:
            delay = round(float(self.trip["t_s"]) - min(onsets), 6)
        speed = self.stop_hit_speed_m_s
        return {
            # every fault asked for; "status" says whether the run reached its onset
            "injected": [{**f.as_dict(), "status": "injected" if on else
                          f"not injected: the run ended at t = {self.simulated_s:g} s first"}
                         for f, on in zip(self.faults, fired, strict=True)],
            "detected": self.trip,
            "detection_delay_s": delay,
            "safe_state": SAFE_STATE if self.trip is not None else None,
            "end_stop_hit_speed_mm_s": None if speed is None else round(speed * 1e3, 3),
            "interrupted": (None if self.interrupted is None else
                            {k: v for k, v in self.interrupted.items() if k != "series"}),
        }

    def fault_fired(self, fault: FaultSpec) -> bool:
        """True when the run reached the fault's onset (a fault acts from ``t >= onset``)."""
        last = self.simulated_s - self.schedule.dt_s  # the last sample simulated
        return fault.time_s is not None and fault.time_s <= last + 1e-9

    def summary(self) -> dict[str, Any]:
        """The JSON summary of ``tumourmimic run --json``."""
        s = self.settings
        out: dict[str, Any] = {
            "controller": s.controller,
            "ilc": s.ilc,
            "trials": [{"trial": t.trial, **_rounded(t.metrics.as_dict())} for t in self.trials],
            # how hard the valves work in the last trial (worst valve; see report.valve_activity)
            "valve_activity_last_trial": (_rounded(self.trials[-1].valve_activity)
                                          if self.trials and self.trials[-1].valve_activity
                                          else None),
            "simulated_s": round(self.simulated_s, 3),
            "wall_s": round(self.wall_s, 3),
            "settle_time_s": round(self.schedule.lead_s, 6),
            "scoring": self.schedule.describe(),
            "error_basis": "end-effector |r_true - r_ref| from the twin's true state",
            "motion": self.schedule.motion.description,
            "rig": self.nominal.name,
            "seed": s.seed,
            "sensor_noise": s.sensor_noise,
            "parameter_mismatch": _mismatch_dict(s.mismatch),
            "identification_s": round(self.identification_s, 3),
            # a replayed segment is centred on home: what was added to the source, mm
            "motion_shift_mm": dict(zip(("LR", "AP", "CC"),
                                        (round(float(v), 4) for v in self.schedule.shift_mm),
                                        strict=True)),
        }
        if self.ilc_summary is not None:
            out["ilc_detail"] = {k: v for k, v in self.ilc_summary.items()
                                 if k not in ("trials", "events")}
        if self.repeatable is not None:
            # periodic motion: the repeating error part of the last trials (what ILC can
            # remove), next to their mean RMS; see report.metrics.repeatable_rms_mm
            out.update(_rounded(self.repeatable))
        out["ilc_events"] = self.events
        # What the guard did (roll-back, freeze) and corrections it bounded; "kappa",
        # "model" and "loaded" are learning bookkeeping, not guard actions.
        out["guard_acted"] = [ev for ev in self.events
                              if ev.get("action") in ("rollback", "frozen", "bound")]
        out["reference_guard"] = self.guard_events
        out["fault"] = self.fault_summary()
        out["complete"] = self.complete
        out["stopped"] = self.stop
        if self.plant_report:
            out.update(self.plant_report)
        return out


def _rounded(d: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        out[k] = {a: float(f"{x:.6g}") for a, x in v.items()} if isinstance(v, dict) else (
            float(f"{v:.6g}") if isinstance(v, float) else v)
    return out


def _mismatch_dict(m: ParameterMismatch) -> dict[str, list[float]]:
    return {name: list(getattr(m, name)) for name in
            ("mass", "friction", "conductance", "dead_volume", "supply_pressure", "sensor_noise")}


def feasibility_limits(rig: RigParams) -> FeasibilityLimits:
    """The rig's own limits in the motion library's terms (mm)."""
    w = rig.workspace
    return FeasibilityLimits(
        workspace_min_mm=tuple(v * 1e3 for v in w.lower_m),  # type: ignore[arg-type]
        workspace_max_mm=tuple(v * 1e3 for v in w.upper_m),  # type: ignore[arg-type]
        velocity_mm_s=tuple(v * 1e3 for v in w.max_velocity_m_s),  # type: ignore[arg-type]
        acceleration_mm_s2=tuple(v * 1e3 for v in w.max_acceleration_m_s2),  # type: ignore[arg-type]
    )


def check_faults_can_act(faults: Sequence[FaultSpec], schedule: Schedule) -> None:
    """Refuse a fault whose onset comes at or after the last scored sample of the run.

    Such a fault falls in the unscored lead-out (periodic motion), the unscored ramp-out
    of the last replay, or after the end of the run, where it never fires: a QA run that
    asks for it would report a fault test that did not happen.

    Raises
    ------
    FaultSpecError
        Naming the fault, its time and the scored span (``allow_late_faults`` to mean it).
    """
    from tumourmimic.twin.faults import FaultSpecError

    end_scored = schedule.lead_s + schedule.trials * schedule.trial_s
    if not schedule.periodic:
        end_scored -= REPLAY_RAMP_S
    for f in faults:
        if f.time_s is None or f.time_s < end_scored - 1e-9:
            continue
        where = ("after the end of the run: it would never be injected"
                 if f.time_s >= schedule.simulated_s - 1e-9 else
                 "in the unscored lead-out, after the last scored sample")
        raise FaultSpecError(
            f"{f.label()}: t = {f.time_s:g} s is {where} (the run lasts "
            f"{schedule.simulated_s:g} s, scored up to {end_scored:g} s); give an earlier "
            "time, more `trials`, or `allow_late_faults` if you mean it", source="faults")


def schedule_feasibility(schedule: Schedule, rig: RigParams,
                         pieces: Sequence[Piece] | None = None) -> tuple[MotionSamples, Any]:
    """The reference of the lead-in, one trial and the lead-out, and its feasibility report.

    ``pieces`` as in :func:`check_schedule_feasible`. Returns the samples (t from the start
    of the run, s; flag in mm) and the :func:`~tumourmimic.motion.check_feasibility` report.
    """
    if pieces is None:
        pieces = [schedule.lead_in(), schedule.trial(1)]
        lead_out = schedule.lead_out()
        if lead_out is not None:
            pieces.append(lead_out)
    flag = np.concatenate([p.flag_mm for p in pieces], axis=1)
    t = np.arange(flag.shape[1]) * schedule.dt_s
    samples = MotionSamples(t, flag, schedule.rate_hz, schedule.motion.description)
    return samples, check_feasibility(samples, feasibility_limits(rig))


def check_schedule_feasible(schedule: Schedule, rig: RigParams,
                            pieces: Sequence[Piece] | None = None) -> None:
    """Refuse a run whose reference leaves the workspace or exceeds the rig's limits.

    Checks the lead-in, one trial (all trials share the reference) and the lead-out:
    ``pieces`` when given (those three of ``schedule``, in that order, the lead-out only
    when there is one), else they are made here.

    Raises
    ------
    InfeasibleMotionError
        Listing every violation with its time and axis.
    """
    _, report = schedule_feasibility(schedule, rig, pieces)
    if not report.feasible:
        problems = report.problems
        more = f" (and {len(problems) - 5} more)" if len(problems) > 5 else ""
        raise InfeasibleMotionError(
            "the rig cannot perform this motion: " + "; ".join(problems[:5]) + more
            + " (times from the start of the run, lead-in included)",
            source="motion")


def reference_limits(rig: RigParams) -> dict[str, np.ndarray]:
    """Cylinder-space limits of the final reference guard (nominal rig), per cylinder.

    ``lo``, ``hi`` (m): the strokes less :data:`GUARD_STROKE_MARGIN_M` at each end;
    ``v_max`` (m/s): the smaller of twice the fastest end-effector speed of the workspace
    limits (the cylinders move at about 0.8 times the end effector) and half the
    flow-limited speed ``C_max rho_0 R T_S / A_A`` (a chamber filled at supply pressure
    at ``x'`` needs ``m' = p_S A |x'| / (R T_S)``; the valve gives at most
    ``C_max rho_0 p_S``), so the controller keeps flow in reserve.
    """
    pn = rig.pneumatics
    ws = rig.workspace
    lo, hi, v_max = [], [], []
    for i, cyl in enumerate(rig.cylinders):
        lo.append(GUARD_STROKE_MARGIN_M)
        hi.append(cyl.stroke_m - GUARD_STROKE_MARGIN_M)
        c_max = min(rig.valves[2 * i + k].sonic_conductance_max_m3_s_pa for k in range(2))
        area = max(cyl.area_a_m2, cyl.area_b_m2)
        v_flow = (c_max * pn.iso6358_reference_density_kg_m3 * pn.gas_constant_j_kg_k
                  * pn.supply_temperature_k / area)
        v_max.append(min(2.0 * max(ws.max_velocity_m_s), 0.5 * v_flow))
    return {"lo": np.array(lo), "hi": np.array(hi), "v_max": np.array(v_max)}


def guard_reference(x_d: np.ndarray, rig: RigParams, *, t0_s: float = 0.0,
                    dt_s: float = 1e-3, where: str = "reference",
                    limits: dict[str, np.ndarray] | None = None
                    ) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """The last check before the controller: clip a cylinder flag (4, N, 3) to the limits.

    Positions outside ``[lo, hi]`` of :func:`reference_limits` are clipped there (their
    derivatives set to 0), speeds above ``v_max`` clipped to ``+-v_max`` (acceleration and
    jerk there set to 0). Non-finite values are refused. ``limits``: the rig's
    :func:`reference_limits`, when the caller keeps them (computed here otherwise).

    Returns
    -------
    (flag, events)
        The flag sent to the controller (a copy when clipped) and one event per cylinder
        and kind of violation: ``{"where", "cylinder", "kind", "t_s", "worst_mm" or
        "worst_mm_s", "limit..."}``, ``t_s`` the first violating sample, s of the run.

    Raises
    ------
    InfeasibleMotionError
        For a non-finite reference.
    """
    if not np.all(np.isfinite(x_d)):
        raise InfeasibleMotionError(f"{where}: the cylinder reference is not finite",
                                    source="reference guard")
    lim = reference_limits(rig) if limits is None else limits
    events: list[dict[str, Any]] = []
    out = x_d
    for i in range(N_CYLINDERS):
        x = x_d[0, :, i]
        bad = (x < lim["lo"][i]) | (x > lim["hi"][i])
        if bad.any():
            k = int(np.argmax(bad))
            worst = float(x[bad][np.argmax(np.abs(x[bad] - 0.5 * (lim["lo"][i]
                                                                  + lim["hi"][i])))])
            events.append({"where": where, "cylinder": i + 1, "kind": "position clipped",
                           "t_s": round(t0_s + k * dt_s, 6), "worst_mm": round(worst * 1e3, 4),
                           "limits_mm": [round(lim["lo"][i] * 1e3, 3),
                                         round(lim["hi"][i] * 1e3, 3)]})
            out = out.copy() if out is x_d else out
            out[0, :, i] = np.clip(x, lim["lo"][i], lim["hi"][i])
            out[1:, bad, i] = 0.0
        v = out[1, :, i]
        fast = np.abs(v) > lim["v_max"][i]
        if fast.any():
            k = int(np.argmax(fast))
            events.append({"where": where, "cylinder": i + 1, "kind": "speed clipped",
                           "t_s": round(t0_s + k * dt_s, 6),
                           "worst_mm_s": round(float(np.max(np.abs(v))) * 1e3, 3),
                           "limit_mm_s": round(float(lim["v_max"][i]) * 1e3, 3)})
            out = out.copy() if out is x_d else out
            out[1, :, i] = np.clip(v, -lim["v_max"][i], lim["v_max"][i])
            out[2:, fast, i] = 0.0
    return out, events


def _view(a: np.ndarray, k0: int, k1: int) -> np.ndarray:
    """Rows ``k0:k1`` of ``a`` as a read-only view."""
    v = a[k0:k1]
    v.flags.writeable = False
    return v


def _bounded_guard(guard: GuardSettings) -> GuardSettings:
    """The learner's guard with its correction bounds set and at most the run's bounds."""
    abs_m = ILC_MAX_ABS_M if guard.max_abs_m is None else min(guard.max_abs_m, ILC_MAX_ABS_M)
    rate = (ILC_MAX_RATE_M_S if guard.max_rate_m_s is None
            else min(guard.max_rate_m_s, ILC_MAX_RATE_M_S))
    return replace(guard, max_abs_m=abs_m, max_rate_m_s=rate)


def learner_settings(ilc: str, periodic: bool, base: ILCSettings | None = None) -> ILCSettings:
    """The ILC settings a run gives its learner (also what ``tumourmimic learn`` uses).

    ``base`` (default :class:`ILCSettings()`) with the algorithm, the kind of trial, the
    run's correction bounds and, for replays, the fade-in and fade-out over the ramps.
    """
    base = base or ILCSettings()
    out = replace(base, algorithm=ilc, periodic=periodic, guard=_bounded_guard(base.guard))
    if not periodic:
        out = replace(out, fade_in_s=REPLAY_RAMP_S, fade_out_s=REPLAY_RAMP_S)
    return out


def _cylinder_flag(flag_mm: np.ndarray, rig: RigParams) -> np.ndarray:
    return kinematics.cylinder_flag_from_end_effector(flag_mm * 1e-3, rig.geometry)


def _series(piece: Piece, res: ClosedLoopResult, t0: float, r_ref: np.ndarray,
            x_ref: np.ndarray, x_d: np.ndarray) -> dict[str, np.ndarray]:
    return {
        "t": t0 + res.t_s, "scored": piece.scored.astype(np.uint8), "r_ref": r_ref,
        "r_true": res.r_true, "r_meas": res.r_meas, "x_ref": x_ref, "x_d": x_d,
        "x_true": res.x_true, "x_meas": res.x_meas, "p_true": res.p_true,
        "p_meas": res.p_meas, "p_des": res.p_des, "u": res.u, "f_u_hat": res.f_u_hat,
        "v_true": res.v_true if res.v_true is not None else np.zeros_like(res.x_true),
    }


def _concat_results(a: ClosedLoopResult, b: ClosedLoopResult, dt: float) -> ClosedLoopResult:
    """``a`` followed by ``b`` (a safe-state hold run on after ``a``'s piece ended)."""
    parts = {}
    for name in ClosedLoopResult.__dataclass_fields__:
        va, vb = getattr(a, name), getattr(b, name)
        if name == "t_s":
            parts[name] = np.concatenate((va, vb + len(va) * dt))
        elif name in ("tripped_at", "geometry"):
            parts[name] = va
        elif va is None or vb is None:
            parts[name] = None
        else:
            parts[name] = np.concatenate((va, vb))
    return ClosedLoopResult(**parts)


def _series_tripped(piece: Piece, res: ClosedLoopResult, t0: float, r_ref: np.ndarray,
                    x_ref: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """The recorded series of a piece a fault interrupted (padded past the piece's end)."""
    n = len(res.t_s)
    m = min(n, piece.flag_mm.shape[1])
    scored = np.zeros(n, dtype=np.uint8)
    scored[:m] = piece.scored[:m]
    if res.tripped_at is not None:
        scored[res.tripped_at:] = 0
    pad = n - m
    r_ref_full = np.concatenate((r_ref, np.repeat(r_ref[-1:], pad, axis=0)))
    x_ref_full = np.concatenate((x_ref[:m], np.repeat(x_ref[m - 1:m], pad, axis=0)))
    return {
        "t": t0 + res.t_s, "scored": scored, "r_ref": r_ref_full,
        "r_true": res.r_true, "r_meas": res.r_meas, "x_ref": x_ref_full, "x_d": res.x_ref,
        "x_true": res.x_true, "x_meas": res.x_meas, "p_true": res.p_true,
        "p_meas": res.p_meas, "p_des": res.p_des, "u": res.u, "f_u_hat": res.f_u_hat,
        "v_true": res.v_true if res.v_true is not None else np.zeros_like(res.x_true),
    }


def _valve_map(settings: RunSettings, true_rig: RigParams, ctrl_rig: RigParams,
               plant: Any) -> ValveMap | None:
    # The cascaded controller's valve inverse: given, or identified on the plant it runs on
    # (the twin offline, the box behind --io); the PID needs none.
    if settings.controller != "cascaded" or settings.valve_map is not None:
        return settings.valve_map
    if plant is None:
        return identify_on_twin(true_rig, ctrl_rig, seed=settings.seed).valve_map
    return plant.identify_valves(ctrl_rig)


def _learner(settings: RunSettings, schedule: Schedule) -> ILCLearner | None:
    # One learner for the trials (None without ILC), started from a stored correction.
    if settings.ilc == "off":
        return None
    learner = ILCLearner(schedule.trial_samples, schedule.dt_s, learner_settings(
        settings.ilc, schedule.periodic, settings.ilc_settings))
    if settings.learned_flag is not None:
        learner.load_correction(settings.learned_flag)
    return learner


def _fade_in(schedule: Schedule) -> np.ndarray:
    # (4, n) flag of the window that fades a loaded correction in over the lead-in.
    return step(np.arange(schedule.trial_samples) * schedule.dt_s, schedule.lead_s)


def _fade_out(schedule: Schedule) -> np.ndarray:
    # (4, n) flag of 1 - step: the last correction faded out over the lead-out.
    w = -step(np.arange(schedule.trial_samples) * schedule.dt_s, schedule.trial_s)
    w[0] += 1.0
    return w


def _valve_budget_check(u: np.ndarray, dt: float, nominal: RigParams) -> dict[str, Any]:
    # A trial's valve activity against the rig's valve-duty budget.
    activity = valve_activity(u, dt, dead_zone=nominal.valves[0].dead_zone,
                              cutoff_hz=nominal.valve_budget.hf_cutoff_hz)
    return budget_check(activity, nominal.valve_budget)


def _detected_fault(trip: dict[str, Any] | None) -> dict[str, Any] | None:
    # The supervisor's report of a detected fault; an e-stop the chunk hook asked for is
    # no fault (it is reported as the run's ``stop``).
    if trip is not None and trip["name"] == "operator-stop":
        return None
    return trip


def _stop_report(stop: dict[str, Any] | None,
                 interrupted: dict[str, Any] | None) -> dict[str, Any] | None:
    # What an operator's stop or e-stop did: an e-stop after the last piece acted on nothing.
    if stop is None:
        return None
    if stop["action"] == ESTOP and interrupted is None:
        return {**stop, "action_taken": "none: the run had ended"}
    return {**stop, "safe_state": SAFE_STATE if stop["action"] == ESTOP else None}


class _Run:
    """One run's closed loop and what it records, piece by piece.

    :func:`run_experiment` builds the plant, the controller and the learner; this class
    runs the lead-in, the trials and the lead-out on them, guards every reference, keeps
    the series, metrics, guard events, an interruption and an operator's stop, and makes
    the :class:`RunResult`.
    """

    def __init__(self, settings: RunSettings, schedule: Schedule, nominal: RigParams,
                 true_rig: RigParams, loop: Any, learner: ILCLearner | None,
                 on_chunk: ChunkHook | None, chunk_s: float) -> None:
        self.settings = settings
        self.schedule = schedule
        self.nominal = nominal
        self.true_rig = true_rig
        self.loop = loop
        self.learner = learner
        self.on_chunk = on_chunk
        self.dt = schedule.dt_s
        self.chunk_samples = (max(1, round(chunk_s / self.dt)) if on_chunk is not None
                              else None)
        self.limits = reference_limits(nominal)
        self.unscored: list[dict[str, np.ndarray]] = []
        self.trials: list[TrialResult] = []
        self.scored_errors: list[np.ndarray] = []  # periodic: the last trials' errors, mm
        self.guard_events: list[dict[str, Any]] = []
        self.interrupted: dict[str, Any] | None = None
        self.stop: dict[str, Any] | None = None
        self._trial_x_ref: np.ndarray | None = None

    def correction(self, trial_index: int) -> np.ndarray:
        """The learner's correction flag (4, n, 3) for a trial (0-based), m."""
        if self.learner is None:
            return np.zeros((4, self.schedule.trial_samples, 3))
        return self.learner.flag_for_trial(trial_index)  # the learner blends each trial once

    def _hook_for(self, piece: Piece,
                  t0: float) -> Callable[[int, int, dict[str, np.ndarray]], bool]:
        # The closed loop's chunk callback: a Chunk to on_chunk, its answer recorded.
        r_ref_piece = piece.flag_mm[0] * 1e-3
        geometry = self.true_rig.geometry
        dt, loop, on_chunk = self.dt, self.loop, self.on_chunk
        assert on_chunk is not None

        def hook(k0: int, k1: int, a: dict[str, np.ndarray]) -> bool:
            chunk = Chunk(piece=piece.kind, trial=piece.trial,
                          t_s=t0 + np.arange(k0, k1) * dt, r_ref=_view(r_ref_piece, k0, k1),
                          x_d=_view(a["x_d"], k0, k1), sensors=_view(a["sensors"], k0, k1),
                          u=_view(a["u"], k0, k1), x_true=_view(a["x_true"], k0, k1),
                          p_true=_view(a["p_true"], k0, k1), safe_state=loop.tripped,
                          geometry=geometry)
            action = check_action(on_chunk(chunk))
            stop = self.stop
            if action in (STOP, ESTOP) and (stop is None or
                                            (action == ESTOP and stop["action"] == STOP)):
                self.stop = {"action": action, "t_s": round(t0 + k1 * dt, 6),
                             "piece": piece.kind, "trial": piece.trial or None,
                             "trials_done": len(self.trials),
                             "trials_requested": self.schedule.trials, "reason": None}
            return action == ESTOP and not loop.tripped

        return hook

    def _x_ref(self, piece: Piece) -> np.ndarray:
        # The piece's cylinder reference; every trial (period or replay) has the same one,
        # mapped once.
        if piece.kind != "trial":
            return _cylinder_flag(piece.flag_mm, self.nominal)
        if self._trial_x_ref is None:
            self._trial_x_ref = _cylinder_flag(piece.flag_mm, self.nominal)
            self._trial_x_ref.setflags(write=False)
        return self._trial_x_ref

    def run_piece(self, piece: Piece, delta: np.ndarray | None
                  ) -> tuple[ClosedLoopResult, np.ndarray, np.ndarray]:
        """Run one piece with the correction ``delta`` added; (result, x_ref, x_d)."""
        loop, dt = self.loop, self.dt
        x_ref = self._x_ref(piece)
        x_d = x_ref if delta is None else x_ref + delta
        where = piece.kind if piece.trial == 0 else f"trial {piece.trial}"
        x_d, ev = guard_reference(x_d, self.nominal, t0_s=loop.time_s, dt_s=dt, where=where,
                                  limits=self.limits)
        self.guard_events.extend(ev)
        res = loop.run(x_d, chunk_samples=self.chunk_samples,
                       on_chunk=None if self.on_chunk is None
                       else self._hook_for(piece, loop.time_s))
        if loop.tripped and not loop.hold_done:
            # the piece ended before the safe state was held long enough: hold on
            hold = loop.run(np.zeros((4, round(DEFAULT_HOLD_S / dt) + 1, 3)))
            res = _concat_results(res, hold, dt)
        return res, x_ref, x_d

    def _interrupt(self, piece: Piece, res: ClosedLoopResult, t0: float,
                   x_ref: np.ndarray) -> None:
        # A trip cut the piece short: keep what it scored before the detection.
        dt = self.dt
        m = min(len(res.t_s), piece.flag_mm.shape[1])
        r_ref = piece.flag_mm[0, :m] * 1e-3
        k_trip = res.tripped_at if res.tripped_at is not None else m
        scored = piece.scored[:m] & (np.arange(m) < k_trip)
        info: dict[str, Any] = {"piece": piece.kind, "trial": piece.trial or None,
                                "complete": False,
                                "recorded_s": round(len(res.t_s) * dt, 6),
                                "scored_samples_before_detection": int(scored.sum())}
        if scored.any():
            info["metrics_before_detection"] = _rounded(
                tracking_metrics(r_ref, res.r_true[:m], scored).as_dict())
        if self.settings.record:
            info["series"] = _series_tripped(piece, res, t0, r_ref, x_ref, dt)
        self.interrupted = info

    def unscored_piece(self, piece: Piece, delta: np.ndarray | None) -> None:
        """Run the lead-in or the lead-out: recorded, not scored."""
        t0 = self.loop.time_s
        res, x_ref, x_d = self.run_piece(piece, delta)
        if self.loop.tripped:
            self._interrupt(piece, res, t0, x_ref[0])
        elif self.settings.record:
            self.unscored.append(_series(piece, res, t0, piece.flag_mm[0] * 1e-3, x_ref[0],
                                         x_d[0]))

    def lead_in(self, lead: Piece) -> None:
        """The lead-in, with a loaded correction faded in on periodic runs."""
        delta = None
        if (self.learner is not None and self.schedule.periodic
                and self.settings.learned_flag is not None):
            delta = leibniz(_fade_in(self.schedule)[:, :, None], self.correction(0))
        self.unscored_piece(lead, delta)

    def run_trials(self, first_trial: Piece,
                   progress: Callable[[str, int], None] | None) -> None:
        """Every trial, each scored on the true state; the learner updated after each."""
        schedule, learner, settings = self.schedule, self.learner, self.settings
        first_trial.flag_mm.setflags(write=False)  # shared by every trial
        for j in range(1, schedule.trials + 1):
            if self.loop.tripped or self.stop is not None:
                break
            # a trial's reference does not depend on j (same period, or the same replay)
            piece = first_trial if j == 1 else replace(first_trial, trial=j)
            t0 = self.loop.time_s
            res, x_ref, x_d = self.run_piece(piece, self.correction(j - 1) if learner else None)
            if self.loop.tripped:
                self._interrupt(piece, res, t0, x_ref[0])
                break
            r_ref = piece.flag_mm[0] * 1e-3
            metrics = tracking_metrics(r_ref, res.r_true, piece.scored)
            if learner is not None:
                learner.update(j - 1, x_ref[0], res.x_meas)
            series = (_series(piece, res, t0, r_ref, x_ref[0], x_d[0]) if settings.record
                      else None)
            activity = (_valve_budget_check(res.u, self.dt, self.nominal)
                        if j == schedule.trials or settings.record else None)
            if schedule.periodic and j > schedule.trials - REPEATABLE_TRIALS:
                self.scored_errors.append((res.r_true - r_ref)[piece.scored] * 1e3)
            self.trials.append(TrialResult(j, metrics, series, activity))
            if progress:
                progress("trial", j)

    def lead_out(self, lead_out: Piece | None) -> None:
        """The lead-out (periodic runs), with the last correction faded out."""
        if lead_out is None or self.loop.tripped:
            return
        delta = None
        if self.learner is not None:
            delta = leibniz(_fade_out(self.schedule)[:, :, None],
                            self.correction(len(self.trials)))
        self.unscored_piece(lead_out, delta)

    def result(self, *, faults: tuple[FaultSpec, ...], wall0: float, ident_s: float,
               plant: Any) -> RunResult:
        """The :class:`RunResult` of what ran."""
        learner, loop = self.learner, self.loop
        # the learner counts trials from 0; the summary from 1, like the trial list
        events = ([{**ev.as_dict(), "trial": ev.trial + 1} for ev in learner.events]
                  if learner is not None else [])
        return RunResult(
            settings=self.settings, schedule=self.schedule, nominal=self.nominal,
            true_rig=self.true_rig, trials=self.trials, unscored=self.unscored,
            ilc_summary=learner.summary() if learner is not None else None, events=events,
            simulated_s=loop.time_s, wall_s=time.perf_counter() - wall0,
            identification_s=ident_s, learner=learner, faults=faults,
            trip=_detected_fault(loop.trip_report()),
            interrupted=self.interrupted, stop=_stop_report(self.stop, self.interrupted),
            stop_hit_speed_m_s=(float(loop.stop_contact[1].max())
                                if loop.stop_contact[1].max() >= 0.0 else None),
            guard_events=self.guard_events,
            repeatable=_repeatable(self.trials, self.scored_errors),
            plant_report=plant.report() if plant is not None else None,
        )


def run_experiment(motion: Motion, nominal: RigParams, settings: RunSettings, *,
                   progress: Callable[[str, int], None] | None = None,
                   on_chunk: ChunkHook | None = None,
                   chunk_s: float = DEFAULT_CHUNK_S, plant: Any = None) -> RunResult:
    """Run the closed loop on the digital twin for ``settings.trials`` trials.

    Parameters
    ----------
    motion : Motion
        End-effector motion, mm.
    nominal : RigParams
        The rig as the controller knows it; the twin runs on a mismatched copy.
    settings : RunSettings
    progress : callable, optional
        ``progress(stage, trials_done)`` after identification and every trial.
    plant : RemotePlant, optional
        Run against this plant (an I/O box on the wall clock,
        :class:`tumourmimic.realtime.loop.RemotePlant`) instead of the offline twin; the
        caller closes it.
    on_chunk : callable, optional
        ``on_chunk(chunk) -> None | "continue" | "stop" | "estop"``, called between
        chunks of the closed loop with a :class:`~tumourmimic.experiment.hooks.Chunk`
        (see :mod:`tumourmimic.experiment.hooks`): live data out, stop or e-stop in.
        Without it the loop runs each piece in one call.
    chunk_s : float, s
        Chunk length with ``on_chunk`` (the numbers do not depend on it).

    Returns
    -------
    RunResult
    """
    wall0 = time.perf_counter()
    params = settings.controller_params or load_controller_params()
    true_rig = apply_mismatch(nominal, settings.mismatch, settings.seed)
    schedule = Schedule(motion, params.rates.control_rate_hz, settings.trials,
                        start_s=settings.start_s, duration_s=settings.duration_s)
    # The pieces are made once: the check and the run use the same ones.
    lead, first_trial, lead_out = schedule.lead_in(), schedule.trial(1), schedule.lead_out()
    check_schedule_feasible(schedule, nominal,
                            [lead, first_trial] + ([lead_out] if lead_out is not None else []))
    faults = tuple(f.at(schedule.lead_s + DEFAULT_DELAY_AFTER_LEAD_S) for f in settings.faults)
    if not settings.allow_late_faults:
        check_faults_can_act(faults, schedule)

    ctrl_rig = settings.controller_rig or nominal
    ident0 = time.perf_counter()
    valve_map = _valve_map(settings, true_rig, ctrl_rig, plant)
    ident_s = time.perf_counter() - ident0
    if progress:
        progress("identified", 0)

    controller = make_controller(settings.controller, ctrl_rig, params, valve_map)
    loop = (ClosedLoop(true_rig, controller, seed=settings.seed,
                       sensor_noise=settings.sensor_noise, nominal=ctrl_rig,
                       supervise=settings.supervise, faults=faults) if plant is None else
            plant.closed_loop(controller, nominal=ctrl_rig, supervise=settings.supervise))
    loop.restart()

    run = _Run(settings, schedule, nominal, true_rig, loop, _learner(settings, schedule),
               on_chunk, chunk_s)
    run.lead_in(lead)
    run.run_trials(first_trial, progress)
    run.lead_out(lead_out)
    return run.result(faults=faults, wall0=wall0, ident_s=ident_s, plant=plant)


def _repeatable(trials: list[TrialResult], errors: list[np.ndarray]) -> dict[str, Any] | None:
    # The error part common to the last REPEATABLE_TRIALS trials of a periodic motion.
    if len(errors) != REPEATABLE_TRIALS or len({e.shape for e in errors}) != 1:
        return None
    last = trials[-REPEATABLE_TRIALS:]
    return {"repeatable_rms_mm": repeatable_rms_mm(np.stack(errors)),
            "repeatable_trials": [t.trial for t in last],
            "repeatable_trials_mean_rms_mm": float(np.mean([t.metrics.rms_mm for t in last]))}
