r"""The plan of a motion for a real-time target: reference, feedforward, first desired.

A trial on the target is what one trial of ``tumourmimic run`` is
(:class:`~tumourmimic.experiment.schedule.Schedule`): for a trace replay, the segment
ramped in and out at rest at its first point ``p``; for a periodic motion, one period.
The target gets, at its sample rate ``1/T`` (the controller's rate):

- per cylinder the reference ``x_ref`` and its derivatives up to jerk (m, m/s, m/s^2,
  m/s^3), mapped from the end-effector reference with the nominal inverse kinematics
  (:func:`~tumourmimic.rig.kinematics.cylinder_flag_from_end_effector`), checked against
  the rig's limits like ``run`` checks them;
- the flatness-based feedforward along it (:mod:`tumourmimic.control.feedforward`):
  desired piston forces, desired chamber pressures and their rates, feedforward valve
  inputs;
- the moves before and after a trial: ``approach`` (from rest at home to the trial's
  start, the run's lead-in) and ``return`` (back home; the approach backwards for a
  replay, the run's lead-out for a periodic motion);
- the first desired trajectory ``desired_001``, equal to the reference.

``PLAN_DIR`` after ``tumourmimic plan``::

    plan.json              motion, rig, controller, valve map, rate, files, hash
    reference.<fmt>        t, x_ref/v_ref/a_ref/j_ref 1..3, r_ref, scored, feedforward
    approach.<fmt>         t, x_ref/v_ref/a_ref/j_ref 1..3 (t < 0: before the trial)
    return.<fmt>           t, x_ref/v_ref/a_ref/j_ref 1..3 (t from the trial's end)
    desired_001.<fmt>      t, x_d/v_d/a_d/j_d 1..3 and the feedforward along x_d
    state/plan.npz         the same arrays, float64, for ``tumourmimic learn``

The plan hash (SHA-256 over the reference flag, the nominal rig, the controller
settings, the valve map and the rate) is written into every file of the plan directory;
a recording that carries another plan's hash is refused.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from tumourmimic import __version__
from tumourmimic.control.feedforward import Feedforward, flatness_feedforward
from tumourmimic.control.parameters import ControllerParams
from tumourmimic.control.valve_map import ValveMap
from tumourmimic.errors import ControllerParameterError, ResultsFileError
from tumourmimic.experiment.runner import check_schedule_feasible
from tumourmimic.experiment.schedule import REPLAY_RAMP_S, Schedule
from tumourmimic.io.atomic import atomic_directory, atomic_path, write_text_atomic
from tumourmimic.io.recordings import RecordingError, SignalTable, write_table
from tumourmimic.io.table_formats import FORMATS, SUFFIX
from tumourmimic.learning.storage import content_hash
from tumourmimic.motion import Motion
from tumourmimic.rig import kinematics
from tumourmimic.rig.params import RigParams

PLAN_FORMAT = "tumourmimic plan 1"
PLAN_JSON = "plan.json"
STATE_DIR = "state"

_FLAG_NAMES = {"ref": ("x_ref", "v_ref", "a_ref", "j_ref"),
               "d": ("x_d", "v_d", "a_d", "j_d")}
_FLAG_UNITS = ("m", "m/s", "m/s^2", "m/s^3")
_FLAG_WHAT = ("position", "velocity", "acceleration", "jerk")


@dataclass
class _PlanArrays:
    """The arrays of a plan and what ``plan.json`` says about them (SI units).

    Attributes
    ----------
    info : the content of ``plan.json`` (without the file list when just computed)
    x_ref : (4, N, 3), reference cylinder flag of one trial
    r_ref : (N, 3), m, reference end effector from home (LR, AP, CC)
    scored : (N,), bool, samples a trial is judged on
    approach, back : cylinder flags of the moves before and after a trial
    """

    info: dict[str, Any]
    x_ref: np.ndarray
    r_ref: np.ndarray
    scored: np.ndarray
    approach: np.ndarray
    back: np.ndarray

    @property
    def hash(self) -> str:
        return str(self.info["hash"])

    @property
    def dt_s(self) -> float:
        return 1.0 / float(self.info["rate_hz"])

    @property
    def n_samples(self) -> int:
        return int(self.info["n_samples"])

    @property
    def periodic(self) -> bool:
        return bool(self.info["periodic"])


@dataclass
class Plan(_PlanArrays):
    """Everything ``tumourmimic plan`` computes: the arrays, and the feedforward.

    Attributes
    ----------
    feedforward : the feedforward along ``x_ref``
    valve_map : the valve map the feedforward inverts (kept in ``state/valve_map.toml``)
    """

    feedforward: Feedforward
    valve_map: ValveMap


def with_rate(params: ControllerParams, rate_hz: float | None) -> ControllerParams:
    """Controller settings at the target's rate ``rate_hz`` (unchanged when None)."""
    if rate_hz is None or rate_hz == params.rates.control_rate_hz:
        return params
    divider = rate_hz / params.rates.outer_rate_hz
    if abs(divider - round(divider)) > 1e-9 or round(divider) < 1:
        raise ControllerParameterError(
            f"{rate_hz:g} Hz is not a whole multiple of the position-loop rate "
            f"{params.rates.outer_rate_hz:g} Hz", source="rate_hz")
    return replace(params, rates=replace(params.rates, control_rate_hz=float(rate_hz)))


def _reverse(flag: np.ndarray) -> np.ndarray:
    """The move ``x(T - t)``: samples reversed, odd derivatives negated."""
    out = flag[:, ::-1, :].copy()
    out[1] *= -1.0
    out[3] *= -1.0
    return out


def _cylinder(flag_mm: np.ndarray, nominal: RigParams) -> np.ndarray:
    return kinematics.cylinder_flag_from_end_effector(flag_mm * 1e-3, nominal.geometry)


def build_plan(motion: Motion, nominal: RigParams, params: ControllerParams,
               valve_map: ValveMap, *, start_s: float = 0.0, duration_s: float | None = None,
               provenance: dict[str, Any] | None = None) -> Plan:
    """Plan one trial of ``motion`` at the controller's rate (see the module docstring).

    Raises
    ------
    InfeasibleMotionError
        The reference leaves the workspace or exceeds the rig's limits.
    """
    rate = params.rates.control_rate_hz
    schedule = Schedule(motion, rate, 1, start_s=start_s, duration_s=duration_s)
    lead, trial, lead_out = schedule.lead_in(), schedule.trial(1), schedule.lead_out()
    check_schedule_feasible(schedule, nominal,
                            [lead, trial] + ([lead_out] if lead_out is not None else []))
    x_ref = _cylinder(trial.flag_mm, nominal)
    approach = _cylinder(lead.flag_mm, nominal)
    back = _cylinder(lead_out.flag_mm, nominal) if lead_out is not None else _reverse(approach)
    ff = flatness_feedforward(x_ref, nominal, params, valve_map)
    digest = content_hash(PLAN_FORMAT, x_ref, approach, back, repr(nominal), repr(params),
                          valve_map.packed(), float(rate))
    n = schedule.trial_samples
    info: dict[str, Any] = {
        "format": PLAN_FORMAT,
        "tumourmimic_version": __version__,
        "hash": digest,
        "motion": motion.description,
        "periodic": schedule.periodic,
        "start_s": schedule.start_s,
        "rate_hz": rate,
        "dt_s": schedule.dt_s,
        "n_samples": n,
        "trial_s": schedule.trial_s,
        # the schedule describes a run of one trial; a plan is for any number of them
        "scoring": schedule.describe().replace("1 replays", "replays").replace(
            "1 trials", "trials"),
        "ramp_s": None if schedule.periodic else REPLAY_RAMP_S,
        "approach_s": approach.shape[1] * schedule.dt_s,
        "return_s": back.shape[1] * schedule.dt_s,
        "rest_mm": (None if schedule.periodic
                    else [round(float(v), 6) for v in schedule.rest_mm]),
        "motion_shift_mm": [round(float(v), 6) for v in schedule.shift_mm],
        "rig": nominal.name,
        "controller": params.source,
        "feedforward_saturated_samples": int(np.count_nonzero(ff.saturated)),
        **(provenance or {}),
    }
    info["rig_hash"] = content_hash(repr(nominal))
    return Plan(info, x_ref, trial.flag_mm[0] * 1e-3, trial.scored.copy(), approach, back, ff,
                valve_map)


# ------------------------------------------------------------------------------ tables


def _flag_signals(flag: np.ndarray, kind: str) -> tuple[dict[str, np.ndarray],
                                                        dict[str, str], dict[str, str]]:
    sig, units, desc = {}, {}, {}
    for m, name in enumerate(_FLAG_NAMES[kind]):
        sig[name] = flag[m]
        units[name] = _FLAG_UNITS[m]
        what = "reference" if kind == "ref" else "desired"
        desc[name] = f"{what} cylinder {_FLAG_WHAT[m]} (cylinders 1, 2, 3)"
    return sig, units, desc


def _ff_signals(ff: Feedforward) -> tuple[dict[str, np.ndarray], dict[str, str],
                                          dict[str, str]]:
    sig = {"force_d": ff.force_n, "p_d": ff.p_d_pa, "dp_d": ff.dp_d_pa_s, "u_ff": ff.u_ff}
    units = {"force_d": "N", "p_d": "Pa", "dp_d": "Pa/s", "u_ff": "1"}
    desc = {"force_d": "feedforward piston force (cylinders 1, 2, 3)",
            "p_d": "desired chamber pressures, absolute (1A, 1B, 2A, 2B, 3A, 3B)",
            "dp_d": "rates of the desired chamber pressures",
            "u_ff": "feedforward valve inputs in [-1, 1] (1A ... 3B)"}
    return sig, units, desc


def _time(n: int, dt: float, t0: float = 0.0) -> np.ndarray:
    return t0 + np.arange(n) * dt


def flag_table(flag: np.ndarray, kind: str, dt: float, meta: dict[str, Any], *,
               t0: float = 0.0, ff: Feedforward | None = None,
               extra: dict[str, tuple[np.ndarray, str, str]] | None = None,
               group: str = "plan") -> SignalTable:
    """A table of a cylinder flag (``kind`` "ref" or "d"), optionally with feedforward."""
    sig: dict[str, np.ndarray] = {"t": _time(flag.shape[1], dt, t0)}
    units = {"t": "s"}
    desc = {"t": "time from the first sample of the trial"}
    for part in (_flag_signals(flag, kind), _ff_signals(ff) if ff is not None else None):
        if part is not None:
            sig.update(part[0])
            units.update(part[1])
            desc.update(part[2])
    for name, (arr, unit, what) in (extra or {}).items():
        sig[name] = arr
        units[name] = unit
        desc[name] = what
    return SignalTable(sig, units, desc, dict(meta), group=group)


def desired_name(trial: int, fmt: str) -> str:
    """File name of the desired trajectory of trial ``trial`` (1-based)."""
    return f"desired_{trial:03d}{SUFFIX[fmt]}"


def desired_table(plan: Plan, x_d: np.ndarray, trial: int, ff: Feedforward) -> SignalTable:
    """The table of ``desired_NNN``: the desired flag and the feedforward along it."""
    meta = {"kind": "desired trajectory", "plan_hash": plan.hash, "trial": trial,
            "rate_hz": float(plan.info["rate_hz"]), "motion": str(plan.info["motion"])}
    return flag_table(x_d, "d", plan.dt_s, meta, ff=ff, group=f"trial_{trial:03d}")


def check_plan_dir(out: Path, force: bool) -> None:
    """Refuse a PLAN_DIR that is a file, or a non-empty folder without ``force``."""
    if out.exists() and not out.is_dir():
        raise ResultsFileError("exists and is not a directory", source=str(out))
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ResultsFileError("exists and is not empty (give `force` to replace it)",
                               source=str(out))


def write_plan(out_dir: str | Path, plan: Plan, fmt: str, *, force: bool = False) -> list[Path]:
    """Write the plan directory as one unit (a temporary sibling renamed into place).

    Raises
    ------
    ResultsFileError
        ``out_dir`` exists and is not empty (without ``force``), or cannot be written.
    """
    if fmt not in FORMATS:
        raise RecordingError(f"unknown format {fmt!r}; use one of {', '.join(FORMATS)}",
                             source="fmt")
    out = Path(out_dir)
    check_plan_dir(out, force)
    # an empty folder given as PLAN_DIR is replaced like any other (one swap, see
    # atomic_directory); it holds nothing to lose
    empty = out.is_dir() and not any(out.iterdir())
    with atomic_directory(out, force=force or empty) as tmp:
        names = _write_plan_files(tmp, plan, fmt)
    return [out / name for name in names]


def _write_plan_files(d: Path, plan: Plan, fmt: str) -> list[str]:
    dt = plan.dt_s
    meta = {"plan_hash": plan.hash, "rate_hz": float(plan.info["rate_hz"]),
            "motion": str(plan.info["motion"])}
    sfx = SUFFIX[fmt]
    ref = flag_table(plan.x_ref, "ref", dt, {**meta, "kind": "reference"},
                     ff=plan.feedforward,
                     extra={"r_ref": (plan.r_ref, "m", "reference end effector from home "
                                      "(LR, AP, CC)"),
                            "scored": (plan.scored.astype(np.float64), "1",
                                       "1 where a trial is judged")})
    n_a = plan.approach.shape[1]
    approach = flag_table(plan.approach, "ref", dt, {**meta, "kind": "approach"},
                          t0=-n_a * dt, group="approach")
    back = flag_table(plan.back, "ref", dt, {**meta, "kind": "return"},
                      t0=plan.n_samples * dt, group="return")
    files = {f"reference{sfx}": ref, f"approach{sfx}": approach, f"return{sfx}": back,
             desired_name(1, fmt): desired_table(plan, plan.x_ref, 1, plan.feedforward)}
    for name, table in files.items():
        write_table(d / name, table, fmt)
    (d / STATE_DIR).mkdir()
    with atomic_path(d / STATE_DIR / "plan.npz") as tmp:
        np.savez(tmp, x_ref=plan.x_ref, r_ref=plan.r_ref, scored=plan.scored,
                 approach=plan.approach, back=plan.back)
    plan.valve_map.save(d / STATE_DIR / "valve_map.toml")
    info = {**plan.info, "file_format": fmt, "files": {
        "reference": f"reference{sfx}", "approach": f"approach{sfx}",
        "return": f"return{sfx}", "first_desired": desired_name(1, fmt)}}
    write_text_atomic(d / PLAN_JSON, json.dumps(info, indent=2) + "\n")
    return [PLAN_JSON, *files, f"{STATE_DIR}/plan.npz", f"{STATE_DIR}/valve_map.toml"]


@dataclass
class LoadedPlan(_PlanArrays):
    """A plan directory as ``learn`` and ``twin play`` need it (``dir``: where it is)."""

    dir: Path

    @property
    def fmt(self) -> str:
        return str(self.info["file_format"])


def load_plan(plan_dir: str | Path) -> LoadedPlan:
    """Read a plan directory written by :func:`write_plan`.

    Raises
    ------
    RecordingError
        Not a plan directory, or its files do not belong together (hash).
    """
    d = Path(plan_dir)
    if not d.is_dir():
        raise RecordingError("not a directory (give the PLAN_DIR of tumourmimic plan)",
                             source=str(d))
    pj = d / PLAN_JSON
    try:
        info = json.loads(pj.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RecordingError("no plan.json: not a plan directory of tumourmimic plan",
                             source=str(d)) from None
    except (OSError, json.JSONDecodeError) as err:
        raise RecordingError(f"cannot read: {err}", source=str(pj)) from None
    if not isinstance(info, dict) or info.get("format") != PLAN_FORMAT:
        raise RecordingError(f"not a plan file (format {PLAN_FORMAT!r} expected)",
                             source=str(pj))
    npz = d / STATE_DIR / "plan.npz"
    try:
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: z[k] for k in ("x_ref", "r_ref", "scored", "approach", "back")}
    except (OSError, KeyError, ValueError) as err:
        raise RecordingError(f"cannot read the plan's arrays: {err}", source=str(npz)) from None
    if arrays["x_ref"].shape != (4, int(info["n_samples"]), 3):
        raise RecordingError("the plan's reference does not match plan.json", source=str(npz))
    return LoadedPlan(info=info, x_ref=arrays["x_ref"], r_ref=arrays["r_ref"],
                      scored=arrays["scored"].astype(bool), approach=arrays["approach"],
                      back=arrays["back"], dir=d)


def plan_setup(plan: LoadedPlan) -> tuple[RigParams, ControllerParams, ValveMap]:
    """The nominal rig, controller settings and valve map the plan was made with.

    Reloaded from what ``plan.json`` names (the rig file, the controller file or profile,
    the rate) and ``state/valve_map.toml``; the rig must still be the one hashed.

    Raises
    ------
    RecordingError
        The rig file changed since the plan was made.
    """
    from tumourmimic.control.parameters import load_controller_params
    from tumourmimic.control.valve_map import load_valve_map
    from tumourmimic.rig import load_rig

    info = plan.info
    nominal = load_rig(info.get("rig_file"))
    if content_hash(repr(nominal)) != info.get("rig_hash"):
        raise RecordingError("the rig file differs from the one this plan was made with; "
                             "make a new plan", source=str(info.get("rig_file") or "rig"))
    params = load_controller_params(info.get("controller_config"),
                                    profile=info.get("profile", "accuracy"))
    params = with_rate(params, float(info["rate_hz"]))
    valve_map = load_valve_map(plan.dir / STATE_DIR / "valve_map.toml")
    return nominal, params, valve_map
