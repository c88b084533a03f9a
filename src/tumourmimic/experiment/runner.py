"""A whole run: motion -> inverse kinematics -> [ILC] -> controller <-> twin -> metrics.

:func:`run_experiment` is what ``tumourmimic run`` does, without the printing and files:

1. the twin's true rig is drawn from the nominal one
   (:func:`~tumourmimic.rig.mismatch.apply_mismatch`); the controller only ever gets the
   nominal rig and the sensor readings;
2. the valves are identified on the twin (blocked-piston experiment), unless a valve map
   is given, as on a real rig's commissioning;
3. the end-effector reference of the run (:class:`~tumourmimic.experiment.schedule.Schedule`)
   is checked against the rig's limits, then mapped to cylinder space (eq. 3 and its
   derivatives);
4. lead-in, trials and lead-out run as ONE continuous closed loop (the rig never stops
   between periods); between trials the ILC, if on, computes the next correction from
   the measured cylinder positions;
5. every trial is judged on the twin's TRUE end-effector position against the reference.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from tumourmimic.control.parameters import ControllerParams, load_controller_params
from tumourmimic.control.valve_map import ValveMap
from tumourmimic.errors import ControllerParameterError, InfeasibleMotionError
from tumourmimic.experiment.closed_loop import (
    ClosedLoop,
    ClosedLoopResult,
    identify_on_twin,
    make_controller,
)
from tumourmimic.experiment.schedule import REPLAY_RAMP_S, Piece, Schedule, smooth_window
from tumourmimic.learning.session import ILCLearner, ILCSettings
from tumourmimic.motion import FeasibilityLimits, Motion, MotionSamples, check_feasibility
from tumourmimic.motion._calculus import leibniz
from tumourmimic.report.metrics import TrackingMetrics, tracking_metrics
from tumourmimic.rig import kinematics
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch
from tumourmimic.rig.params import RigParams

ILC_CHOICES = ("off", "heuristic", "norm-optimal")
CONTROLLER_CHOICES = ("cascaded", "pid")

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
}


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
    learned_flag: np.ndarray | None = None
    record: bool = True

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLER_CHOICES:
            raise ControllerParameterError(
                f"unknown controller {self.controller!r}; use {' or '.join(CONTROLLER_CHOICES)}",
                source="--controller")
        if self.ilc not in ILC_CHOICES:
            raise ControllerParameterError(
                f"unknown ILC {self.ilc!r}; use one of {', '.join(ILC_CHOICES)}", source="--ilc")


@dataclass
class TrialResult:
    """One trial: its metrics (true state) and, if recorded, its time series."""

    trial: int
    metrics: TrackingMetrics
    series: dict[str, np.ndarray] | None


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

    def summary(self) -> dict[str, Any]:
        """The JSON summary of ``tumourmimic run --json``."""
        s = self.settings
        out: dict[str, Any] = {
            "controller": s.controller,
            "ilc": s.ilc,
            "trials": [{"trial": t.trial, **_rounded(t.metrics.as_dict())} for t in self.trials],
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
        }
        if self.ilc_summary is not None:
            out["ilc_detail"] = {k: v for k, v in self.ilc_summary.items()
                                 if k not in ("trials", "events")}
        out["ilc_events"] = self.events
        out["guard_acted"] = [ev for ev in self.events if ev.get("action") != "kappa"]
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


def check_schedule_feasible(schedule: Schedule, rig: RigParams) -> None:
    """Refuse a run whose reference leaves the workspace or exceeds the rig's limits.

    Checks the lead-in, one trial (all trials share the reference) and the lead-out.

    Raises
    ------
    InfeasibleMotionError
        Listing every violation with its time and axis.
    """
    pieces = [schedule.lead_in(), schedule.trial(1)]
    lead_out = schedule.lead_out()
    if lead_out is not None:
        pieces.append(lead_out)
    flag = np.concatenate([p.flag_mm for p in pieces], axis=1)
    t = np.arange(flag.shape[1]) * schedule.dt_s
    samples = MotionSamples(t, flag, schedule.rate_hz, schedule.motion.description)
    report = check_feasibility(samples, feasibility_limits(rig))
    if not report.feasible:
        problems = report.problems
        more = f" (and {len(problems) - 5} more)" if len(problems) > 5 else ""
        raise InfeasibleMotionError(
            "the rig cannot perform this motion: " + "; ".join(problems[:5]) + more
            + " (times from the start of the run, lead-in included)",
            source="motion")


def _cylinder_flag(flag_mm: np.ndarray, rig: RigParams) -> np.ndarray:
    return kinematics.cylinder_flag_from_end_effector(flag_mm * 1e-3, rig.geometry)


def _series(piece: Piece, res: ClosedLoopResult, t0: float, r_ref: np.ndarray,
            x_ref: np.ndarray, x_d: np.ndarray) -> dict[str, np.ndarray]:
    return {
        "t": t0 + res.t_s, "scored": piece.scored.astype(np.uint8), "r_ref": r_ref,
        "r_true": res.r_true, "r_meas": res.r_meas, "x_ref": x_ref, "x_d": x_d,
        "x_true": res.x_true, "x_meas": res.x_meas, "p_true": res.p_true,
        "p_meas": res.p_meas, "p_des": res.p_des, "u": res.u, "f_u_hat": res.f_u_hat,
    }


def run_experiment(motion: Motion, nominal: RigParams, settings: RunSettings, *,
                   progress: Callable[[str, int], None] | None = None) -> RunResult:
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

    Returns
    -------
    RunResult
    """
    wall0 = time.perf_counter()
    params = settings.controller_params or load_controller_params()
    true_rig = apply_mismatch(nominal, settings.mismatch, settings.seed)
    schedule = Schedule(motion, params.rates.control_rate_hz, settings.trials,
                        start_s=settings.start_s, duration_s=settings.duration_s)
    check_schedule_feasible(schedule, nominal)

    ident0 = time.perf_counter()
    valve_map = settings.valve_map
    if settings.controller == "cascaded" and valve_map is None:
        valve_map = identify_on_twin(true_rig, nominal, seed=settings.seed).valve_map
    ident_s = time.perf_counter() - ident0
    if progress:
        progress("identified", 0)

    controller = make_controller(settings.controller, nominal, params, valve_map)
    loop = ClosedLoop(true_rig, controller, seed=settings.seed,
                      sensor_noise=settings.sensor_noise)
    loop.restart()
    dt = schedule.dt_s
    n = schedule.trial_samples

    learner = None
    if settings.ilc != "off":
        base = settings.ilc_settings or ILCSettings()
        ilc_settings = replace(base, algorithm=settings.ilc, periodic=schedule.periodic)
        if not schedule.periodic:
            ilc_settings = replace(ilc_settings, fade_in_s=REPLAY_RAMP_S,
                                   fade_out_s=REPLAY_RAMP_S)
        learner = ILCLearner(n, dt, ilc_settings)
        if settings.learned_flag is not None:
            learner.load_correction(settings.learned_flag)

    def correction(trial_index: int) -> np.ndarray:
        if learner is None:
            return np.zeros((4, n, 3))
        return learner.flag_for_trial(trial_index)

    unscored: list[dict[str, np.ndarray]] = []
    trials: list[TrialResult] = []

    def run_piece(piece: Piece, delta: np.ndarray | None) -> tuple[ClosedLoopResult,
                                                                    np.ndarray, np.ndarray]:
        x_ref = _cylinder_flag(piece.flag_mm, nominal)
        x_d = x_ref if delta is None else x_ref + delta
        return loop.run(x_d), x_ref, x_d

    # lead-in, with a loaded correction faded in on periodic runs
    lead = schedule.lead_in()
    delta = None
    if learner is not None and schedule.periodic and settings.learned_flag is not None:
        w = smooth_window(np.arange(n) * dt, schedule.lead_s)[:, :, None]
        delta = leibniz(w, correction(0))
    t0 = loop.time_s
    res, x_ref, x_d = run_piece(lead, delta)
    if settings.record:
        unscored.append(_series(lead, res, t0, lead.flag_mm[0] * 1e-3, x_ref[0], x_d[0]))

    for j in range(1, schedule.trials + 1):
        piece = schedule.trial(j)
        t0 = loop.time_s
        res, x_ref, x_d = run_piece(piece, correction(j - 1) if learner else None)
        r_ref = piece.flag_mm[0] * 1e-3
        metrics = tracking_metrics(r_ref, res.r_true, piece.scored)
        if learner is not None:
            learner.update(j - 1, x_ref[0], res.x_meas)
        series = _series(piece, res, t0, r_ref, x_ref[0], x_d[0]) if settings.record else None
        trials.append(TrialResult(j, metrics, series))
        if progress:
            progress("trial", j)

    lead_out = schedule.lead_out()
    if lead_out is not None:
        delta = None
        if learner is not None:
            w = smooth_window(np.arange(n) * dt, schedule.trial_s)
            w = -w
            w[0] += 1.0
            delta = leibniz(w[:, :, None], correction(schedule.trials))
        t0 = loop.time_s
        res, x_ref, x_d = run_piece(lead_out, delta)
        if settings.record:
            unscored.append(_series(lead_out, res, t0, lead_out.flag_mm[0] * 1e-3, x_ref[0],
                                    x_d[0]))

    # the learner counts trials from 0; the summary from 1, like the trial list
    events = ([{**ev.as_dict(), "trial": ev.trial + 1} for ev in learner.events]
              if learner is not None else [])
    return RunResult(
        settings=settings, schedule=schedule, nominal=nominal, true_rig=true_rig,
        trials=trials, unscored=unscored,
        ilc_summary=learner.summary() if learner is not None else None, events=events,
        simulated_s=loop.time_s, wall_s=time.perf_counter() - wall0,
        identification_s=ident_s, learner=learner,
    )
