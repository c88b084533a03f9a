r"""One learning step from one recorded trial, with the learner of ``tumourmimic run``.

The learner (:class:`~tumourmimic.learning.session.ILCLearner`, settings of
:func:`~tumourmimic.experiment.runner.learner_settings`) is deterministic: its whole
state after ``j`` trials (gain schedule, guard history and best corrections, the
identified phase lead or lifted model, the correction targets) is a function of the
reference and the ``j`` measured trials it was given, in order. ``PLAN_DIR/state`` keeps
exactly those inputs (``x_meas_NNN.npy``, float64, no pickles) and ``learner.json``
(algorithm, trials, recordings and their SHA-256); each ``learn`` call rebuilds the
learner by feeding it the stored trials again, then the new one. The update computed from
files is therefore the in-process update, bit for bit, and ``--reject`` is dropping the
last stored trial.

Trial ``j`` (1-based) runs ``desired_j = x_ref + flag_for_trial(j - 1)``; learning from
its recording (:meth:`ILCLearner.update` with index ``j - 1``) gives
``desired_(j+1)``, as ``run`` does between its trials.

What a recording must hold (flat column names of :mod:`tumourmimic.io.recordings`; other
names through ``--map NAME=VAR[:UNIT]``): ``t`` (s, 0 at the first sample of the
trial; samples before 0 or after the trial are ignored), ``x_d1..3`` and ``x_meas1..3``
(m or mm). Optional ``r_true_LR/AP/CC`` (m or mm, end effector from home): the twin's
true end effector, for the true error. Checked before anything is written: every
variable present, a known unit, finite, the sample rate, no gap, the whole trial
covered, the plan hash and trial number when the file carries them, and that ``x_d`` is
the current desired trajectory.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tumourmimic.experiment.runner import learner_settings
from tumourmimic.io.atomic import atomic_path, write_text_atomic
from tumourmimic.io.digest import file_sha256
from tumourmimic.io.recordings import RecordingError, read_columns, write_table
from tumourmimic.learning.session import ALGORITHMS, ILCLearner
from tumourmimic.offline.plan import STATE_DIR, LoadedPlan, desired_name, desired_table
from tumourmimic.report.metrics import tracking_metrics

LEARNER_JSON = "learner.json"
REQUIRED = ("t", "x_d1", "x_d2", "x_d3", "x_meas1", "x_meas2", "x_meas3")
TRUE_COLUMNS = ("r_true_LR", "r_true_AP", "r_true_CC")
#: Unit names accepted per quantity and their factor to SI.
LENGTH_UNITS = {"m": 1.0, "mm": 1e-3, "um": 1e-6, "µm": 1e-6}
TIME_UNITS = {"s": 1.0, "ms": 1e-3}
#: A recording's x_d may differ from the desired file by this much (float32 logging).
X_D_TOLERANCE_M = 1e-6


class LearnError(RecordingError):
    """A learn call refused (bad recording, wrong plan, nothing to reject)."""


# ------------------------------------------------------------------------------ state


@dataclass
class LearnerState:
    """``PLAN_DIR/state/learner.json`` and the stored trials."""

    algorithm: str | None
    trials: list[dict[str, Any]]
    rejected: list[dict[str, Any]]

    @property
    def done(self) -> int:
        return len(self.trials)


def _state_dir(plan: LoadedPlan) -> Path:
    return plan.dir / STATE_DIR


def load_state(plan: LoadedPlan) -> LearnerState:
    path = _state_dir(plan) / LEARNER_JSON
    if not path.exists():
        return LearnerState(None, [], [])
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        return LearnerState(doc.get("algorithm"), list(doc["trials"]),
                            list(doc.get("rejected", [])))
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise LearnError(f"cannot read the learner state: {err}", source=str(path)) from None


def _save_state(plan: LoadedPlan, state: LearnerState) -> None:
    doc = {"format": "tumourmimic learner state 1", "plan_hash": plan.hash,
           "algorithm": state.algorithm, "trials": state.trials, "rejected": state.rejected}
    write_text_atomic(_state_dir(plan) / LEARNER_JSON, json.dumps(doc, indent=2) + "\n")


def _x_meas_path(plan: LoadedPlan, trial: int) -> Path:
    return _state_dir(plan) / f"x_meas_{trial:03d}.npy"


def stored_trials(plan: LoadedPlan, state: LearnerState) -> list[np.ndarray]:
    """The measured cylinder positions (N, 3), m, of every trial learned from, in order."""
    out = []
    for entry in state.trials:
        path = _x_meas_path(plan, int(entry["trial"]))
        try:
            x = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as err:
            raise LearnError(f"cannot read a stored trial: {err}", source=str(path)) from None
        if x.shape != (plan.n_samples, 3):
            raise LearnError("a stored trial does not fit the plan", source=str(path))
        out.append(x)
    return out


def rebuild_learner(plan: LoadedPlan, algorithm: str,
                    trials: list[np.ndarray]) -> ILCLearner:
    """The learner after the trials ``trials`` (the same calls ``run`` makes)."""
    learner = ILCLearner(plan.n_samples, plan.dt_s, learner_settings(algorithm, plan.periodic))
    x_ref = plan.x_ref[0]
    for j, x_meas in enumerate(trials):
        learner.update(j, x_ref, x_meas)
    return learner


def desired_flag(plan: LoadedPlan, learner: ILCLearner, trial: int) -> np.ndarray:
    """The desired cylinder flag (4, N, 3) of trial ``trial`` (1-based)."""
    return plan.x_ref + learner.flag_for_trial(trial - 1)


# ------------------------------------------------------------------------------ reading


def parse_map(text: str | None) -> dict[str, tuple[str, str | None]]:
    """``--map NAME=VAR[:UNIT],...`` -> {NAME: (VAR, UNIT or None)}."""
    out: dict[str, tuple[str, str | None]] = {}
    if not text:
        return out
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        name, sep, var = item.partition("=")
        if not sep or not name.strip() or not var.strip():
            raise LearnError(f"{item!r}: give NAME=VAR or NAME=VAR:UNIT (e.g. "
                             "x_meas1=Pos1:mm)", source="mapping")
        name = name.strip()
        known = (*REQUIRED, *TRUE_COLUMNS)
        if name not in known:
            raise LearnError(f"unknown name {name!r}; map onto {', '.join(known)}",
                             source="mapping")
        var, colon, unit = var.strip().rpartition(":") if ":" in var else (var.strip(), "", "")
        out[name] = (var.strip(), unit.strip() if colon else None)
    return out


@dataclass
class Trial:
    """One trial cut from a recording, SI."""

    x_d: np.ndarray      # (N, 3) m
    x_meas: np.ndarray   # (N, 3) m
    r_true: np.ndarray | None  # (N, 3) m
    meta: dict[str, str]


def _unit_factor(unit: str, table: dict[str, float], where: str, var: str) -> float:
    u = unit.strip()
    if u not in table:
        got = f"unit {u!r}" if u else "no unit"
        raise LearnError(f"variable {var!r}: {got}; use one of {', '.join(table)} (or give "
                         f"it with `mapping` NAME={var}:UNIT)", source=where)
    return table[u]


def read_trial(path: str | Path, plan: LoadedPlan,
               mapping: dict[str, tuple[str, str | None]] | None = None) -> Trial:
    """Read and check one recorded trial (see the module docstring).

    Raises
    ------
    LearnError
        One line naming the file, the variable and the problem.
    """
    cols = read_columns(path)
    where = str(path)
    mapping = mapping or {}
    meta = cols.meta

    def column(name: str, units: dict[str, float], required: bool = True
               ) -> tuple[np.ndarray, str] | None:
        var, unit = mapping.get(name, (name, None))
        if var not in cols.data:
            if not required:
                return None
            hint = "" if name in mapping else " (name it with `mapping` " + name + "=VAR)"
            raise LearnError(f"variable {var!r} is missing{hint}", source=where)
        arr = cols.data[var]
        unit = cols.units.get(var, "") if unit is None else unit
        factor = _unit_factor(unit, units, where, var)
        bad = ~np.isfinite(arr)
        if bad.any():
            k = int(np.argmax(bad))
            raise LearnError(f"variable {var!r}: {int(bad.sum())} samples are NaN or "
                             f"infinite (first at sample {k + 1})", source=where)
        return arr * factor, var

    t_col = column("t", TIME_UNITS)
    assert t_col is not None
    t, t_var = t_col
    n, dt = plan.n_samples, plan.dt_s
    if t.size < 2:
        raise LearnError(f"variable {t_var!r}: fewer than two samples", source=where)
    steps = np.diff(t)
    step = float(np.median(steps))
    if not math.isclose(step, dt, rel_tol=1e-6):
        rate = "no rate" if step <= 0 else f"{1.0 / step:.6g} Hz"
        raise LearnError(f"variable {t_var!r}: sample rate {rate}, the plan's is "
                         f"{1.0 / dt:.6g} Hz", source=where)
    gap = np.abs(steps - dt) > 0.01 * dt
    if gap.any():
        k = int(np.argmax(gap))
        raise LearnError(f"variable {t_var!r}: gap or jitter in the time axis at "
                         f"t = {t[k]:.6g} s (step {steps[k] * 1e3:.6g} ms, the plan's "
                         f"{dt * 1e3:.6g} ms)", source=where)
    # the trial: the samples with 0 <= t < N T
    k0 = int(np.searchsorted(t, -0.5 * dt))
    if k0 >= t.size or abs(t[k0]) > 0.5 * dt:
        raise LearnError(f"variable {t_var!r}: no sample at t = 0 (the trial's first "
                         f"sample); it runs from {t[0]:.6g} s to {t[-1]:.6g} s", source=where)
    if t.size - k0 < n:
        raise LearnError(f"variable {t_var!r}: too short: covers "
                         f"{(t.size - k0) * dt:.6g} s of the trial's {n * dt:.6g} s",
                         source=where)
    cut = slice(k0, k0 + n)

    def three(prefix: str, names: tuple[str, ...], required: bool) -> np.ndarray | None:
        parts = []
        for name in names:
            c = column(name, LENGTH_UNITS, required)
            if c is None:
                return None
            if c[0].shape != t.shape:
                raise LearnError(f"variable {c[1]!r}: {c[0].size} samples, the time axis "
                                 f"{t.size}", source=where)
            parts.append(c[0][cut])
        return np.column_stack(parts)

    x_d = three("x_d", ("x_d1", "x_d2", "x_d3"), True)
    x_meas = three("x_meas", ("x_meas1", "x_meas2", "x_meas3"), True)
    r_true = three("r_true", TRUE_COLUMNS, False)
    assert x_d is not None and x_meas is not None
    got_hash = meta.get("plan_hash")
    if got_hash is not None and got_hash != plan.hash:
        raise LearnError(f"variable 'plan_hash': the recording belongs to plan "
                         f"{got_hash[:12]}..., this plan is {plan.hash[:12]}...", source=where)
    return Trial(x_d, x_meas, r_true, dict(meta))


def _check_desired(trial: Trial, x_d_flag: np.ndarray, current: int, plan: LoadedPlan,
                   where: str, mapping: dict[str, tuple[str, str | None]]) -> None:
    rec_trial = trial.meta.get("trial")
    if rec_trial is not None:
        try:
            number = int(float(rec_trial))
        except ValueError:
            number = None
        if number is not None and number != current:
            raise LearnError(f"variable 'trial': the recording is of trial {number}, the "
                             f"current desired trajectory is {desired_name(current, plan.fmt)}",
                             source=where)
    dev = np.abs(trial.x_d - x_d_flag[0])
    worst = dev.max(axis=0)
    for i in range(3):
        if worst[i] > X_D_TOLERANCE_M:
            k = int(np.argmax(dev[:, i]))
            var = mapping.get(f"x_d{i + 1}", (f"x_d{i + 1}", None))[0]
            raise LearnError(
                f"variable {var!r}: does not follow the current desired trajectory "
                f"{desired_name(current, plan.fmt)} (off by {worst[i] * 1e3:.4g} mm at "
                f"t = {k * plan.dt_s:.6g} s; tolerance {X_D_TOLERANCE_M * 1e3:g} mm)",
                source=where)


# ------------------------------------------------------------------------------ the step


def _metrics(plan: LoadedPlan, geometry_x_to_r, x_meas: np.ndarray,
             r_true: np.ndarray | None) -> dict[str, Any]:
    s = plan.scored
    e = (plan.x_ref[0] - x_meas)[s] * 1e3
    rms = {f"cylinder_{i + 1}": float(np.sqrt(np.mean(e[:, i] ** 2))) for i in range(3)}
    mx = {f"cylinder_{i + 1}": float(np.max(np.abs(e[:, i]))) for i in range(3)}
    if geometry_x_to_r is not None:
        m = tracking_metrics(plan.r_ref, geometry_x_to_r(x_meas), s)
        rms["end_effector"] = m.rms_mm
        mx["end_effector"] = m.max_mm
    out: dict[str, Any] = {"rms_mm": _r(rms), "max_mm": _r(mx)}
    if r_true is not None:
        tm = tracking_metrics(plan.r_ref, r_true, s)
        out["true"] = {"rms_mm": _f(tm.rms_mm), "max_mm": _f(tm.max_mm),
                       "rms_axis_mm": _r(tm.rms_axis_mm)}
    return out


def _f(x: float) -> float:
    return float(f"{x:.6g}")


def _r(d: dict[str, float]) -> dict[str, float]:
    return {k: _f(v) for k, v in d.items()}


@dataclass
class StepResult:
    """What one learn call did: the JSON summary and the files written."""

    summary: dict[str, Any]
    written: list[Path]


def learn_step(plan: LoadedPlan, recording: str | Path, *, algorithm: str | None,
               mapping: dict[str, tuple[str, str | None]] | None = None,
               end_effector=None, feedforward=None, plot: bool = True) -> StepResult:
    """Learn from the recording of the current trial; write the next desired trajectory.

    Parameters
    ----------
    plan : the plan directory
    recording : the recorded trial
    algorithm : "heuristic" or "norm-optimal"; None: the one of the earlier calls
        (heuristic on the first)
    mapping : ``--map``
    end_effector : callable (N, 3) x_C -> (N, 3) r, m: the nominal forward kinematics
        for the measured end-effector error (omitted when None)
    feedforward : callable flag -> Feedforward along a desired flag (for the desired
        file); None: the desired file holds the flag only
    plot : write ``learn_NNN.png``

    Raises
    ------
    LearnError
        A refused call; nothing in the plan directory has changed.
    """
    state = load_state(plan)
    mapping = mapping or {}
    where = str(recording)
    if algorithm is not None and algorithm not in ALGORITHMS:
        raise LearnError(f"unknown ILC {algorithm!r}; use {' or '.join(ALGORITHMS)}",
                         source="algorithm")
    if state.algorithm is not None and algorithm is not None and algorithm != state.algorithm:
        raise LearnError(f"this plan learns with {state.algorithm} ILC since its first "
                         f"learn call; give that or nothing", source="algorithm")
    algo = state.algorithm or algorithm or "heuristic"
    current = state.done + 1
    history = stored_trials(plan, state)
    learner = rebuild_learner(plan, algo, history)
    x_d_now = desired_flag(plan, learner, current)
    trial = read_trial(recording, plan, mapping)
    _check_desired(trial, x_d_now, current, plan, where, mapping)

    # ---- everything checked: learn, then write (outputs first, the state last)
    events_before = len(learner.events)
    learner.update(current - 1, plan.x_ref[0], trial.x_meas)
    nxt = current + 1
    x_d_next = desired_flag(plan, learner, nxt)
    new_events = [{**ev.as_dict(), "trial": ev.trial + 1}
                  for ev in learner.events[events_before:]]
    ff = feedforward(x_d_next) if feedforward is not None else None
    written: list[Path] = []
    desired_path = plan.dir / desired_name(nxt, plan.fmt)
    table = desired_table(plan, x_d_next, nxt, ff) if ff is not None else None
    if table is None:
        from tumourmimic.offline.plan import flag_table

        table = flag_table(x_d_next, "d", plan.dt_s,
                           {"kind": "desired trajectory", "plan_hash": plan.hash,
                            "trial": nxt}, group=f"trial_{nxt:03d}")
    write_table(desired_path, table, plan.fmt)
    written.append(desired_path)

    metrics = _metrics(plan, end_effector, trial.x_meas, trial.r_true)
    curve = [*(e.get("metrics") for e in state.trials), metrics]
    summary: dict[str, Any] = {
        "trial": current,
        "recording": str(recording),
        **metrics,
        "next_desired": str(desired_path),
        "ilc": algo,
        # what the guard decided on this trial (roll-back, freeze, bound), and every
        # event of the learner in this step (phase lead, model, ...)
        "guard": [ev for ev in new_events if ev.get("action") in ("rollback", "frozen",
                                                                  "bound")],
        "events": new_events,
        "gain_scale": [float(ax.gain_scale) for ax in learner.axes],
        "learning_gain": [float(ax.learning_gain) for ax in learner.axes],
        "correction_max_mm": [float(v) for v in
                              np.max(np.abs(x_d_next[0] - plan.x_ref[0]), axis=0) * 1e3],
        "error_basis": ("measured: cylinders x_ref - x_meas, end effector from x_meas "
                        "with the nominal kinematics; true: the recording's r_true"),
        "learning_curve": [{"trial": k + 1, "rms_mm": c["rms_mm"],
                            **({"true_rms_mm": c["true"]["rms_mm"]} if "true" in c else {})}
                           for k, c in enumerate(curve)],
    }
    summary_path = plan.dir / f"learn_{current:03d}.json"
    write_text_atomic(summary_path, json.dumps(summary, indent=2) + "\n")
    written.append(summary_path)
    if plot:
        from tumourmimic.offline.figure import plot_learn_step

        png = plan.dir / f"learn_{current:03d}.png"
        plot_learn_step(png, plan, trial.x_meas, x_d_now, x_d_next, curve, current)
        written.append(png)
    with atomic_path(_x_meas_path(plan, current)) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, trial.x_meas, allow_pickle=False)
    state.algorithm = algo
    state.trials.append({"trial": current, "recording": str(Path(recording).resolve()),
                         "sha256": file_sha256(Path(recording)), "metrics": metrics,
                         "outputs": [p.name for p in written]})
    _save_state(plan, state)
    return StepResult(summary, written)


def reject_last(plan: LoadedPlan) -> StepResult:
    """Undo the last learn step: its outputs move to ``rejected/``, the learner forgets it.

    Raises
    ------
    LearnError
        Nothing to reject (no learn step yet).
    """
    state = load_state(plan)
    if not state.trials:
        raise LearnError("nothing to reject: no trial has been learned from yet "
                         f"({desired_name(1, plan.fmt)} is the reference itself)",
                         source=str(plan.dir))
    last = state.trials[-1]
    j = int(last["trial"])
    k = 1 + sum(1 for r in state.rejected if int(r["trial"]) == j)
    dest = plan.dir / "rejected" / f"trial_{j:03d}_{k}"
    dest.mkdir(parents=True, exist_ok=False)
    moved = []
    for name in [*last["outputs"]]:
        src = plan.dir / name
        if src.exists():
            os.replace(src, dest / name)
            moved.append(dest / name)
    xm = _x_meas_path(plan, j)
    if xm.exists():
        shutil.move(str(xm), str(dest / xm.name))
    state.trials.pop()
    state.rejected.append({**last, "moved_to": str(dest.relative_to(plan.dir))})
    if not state.trials:
        state.algorithm = None  # nothing learned any more: the next call may choose
    _save_state(plan, state)
    summary = {"rejected_trial": j, "moved_to": str(dest),
               "current_desired": str(plan.dir / desired_name(j, plan.fmt)),
               "trials_learned": len(state.trials)}
    return StepResult(summary, moved)
