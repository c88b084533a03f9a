r"""One trial of a plan on the digital twin, run the way a real-time target runs it.

``tumourmimic twin play`` stands in for the rig: the twin (the nominal rig with the
parameter mismatch of ``seed``, as in ``run``) starts at rest at home, the cascaded
controller follows the plan's approach, then the given desired trajectory, then the
return move, in one continuous closed loop, and the recording is written as a target
would log it (:mod:`tumourmimic.io.recordings`): time from the trial's first sample
(negative during the approach), ``x_d`` and ``x_meas`` per cylinder, measured pressures,
valve inputs and, because the twin is the plant, the TRUE cylinder positions and end
effector (``x_true``, ``r_true``), so that ``learn`` can report the true error.

Every play of one seed runs on the same true rig (it is the same plant); the sensor
noise is drawn from ``(seed, trial)``, so two trials see different noise, as two trials
on a rig do. Every piece passes the run's final reference guard
(:func:`~tumourmimic.experiment.runner.guard_reference`). For a periodic motion the
approach is the run's lead-in, with the desired correction faded in along it, and the
return its lead-out with the correction faded out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from tumourmimic.control.parameters import ControllerParams
from tumourmimic.control.valve_map import ValveMap
from tumourmimic.errors import TumourMimicError
from tumourmimic.experiment.closed_loop import ClosedLoop, identify_on_twin, make_controller
from tumourmimic.experiment.runner import guard_reference, reference_limits
from tumourmimic.flags import leibniz, step
from tumourmimic.report.metrics import tracking_metrics
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch
from tumourmimic.rig.params import RigParams


class PlayFault(TumourMimicError):
    """The safety supervisor ended the trial; ``report`` is its trip report
    (:func:`tumourmimic.control.supervisor.describe_trip`)."""

    def __init__(self, message: str, *, report: dict[str, Any] | None = None,
                 source: str | None = None):
        super().__init__(message, source=source)
        self.report = dict(report or {})


@dataclass
class PlayResult:
    """The recording of one trial and what was judged on the twin's true state."""

    signals: dict[str, np.ndarray]
    units: dict[str, str]
    descriptions: dict[str, str]
    true_metrics: dict[str, Any]
    guard_events: list[dict[str, Any]]
    identification: str


def noise_seed(seed: int, trial: int) -> int:
    """Sensor-noise seed of trial ``trial`` of plant ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(trial)]).generate_state(1)[0])


def play_trial(plan: Any, x_d: np.ndarray, trial: int, nominal: RigParams,
               params: ControllerParams, *, seed: int = 0,
               valve_map: ValveMap | None = None, sensor_noise: bool = True,
               mismatch: ParameterMismatch | None = None) -> PlayResult:
    """Run approach, trial ``trial`` with the desired flag ``x_d`` (4, N, 3), return.

    Raises
    ------
    PlayFault
        The supervisor tripped; nothing is recorded.
    """
    true_rig = apply_mismatch(nominal, mismatch or ParameterMismatch(), seed)
    how = "given valve map"
    if valve_map is None:
        valve_map = identify_on_twin(true_rig, nominal, seed=seed).valve_map
        how = f"identified on the twin (seed {seed})"
    controller = make_controller("cascaded", nominal, params, valve_map)
    loop = ClosedLoop(true_rig, controller, seed=noise_seed(seed, trial),
                      sensor_noise=sensor_noise, nominal=nominal, supervise=True)
    loop.restart()
    dt = plan.dt_s
    n = plan.n_samples
    limits = reference_limits(nominal)
    delta = x_d - plan.x_ref
    approach, back = plan.approach, plan.back
    if plan.periodic:
        w = step(np.arange(approach.shape[1]) * dt, approach.shape[1] * dt)
        approach = approach + leibniz(w[:, :, None], delta[:, :approach.shape[1]])
        w = step(np.arange(back.shape[1]) * dt, back.shape[1] * dt)
        w = -w
        w[0] += 1.0
        back = back + leibniz(w[:, :, None], delta[:, :back.shape[1]])
    events: list[dict[str, Any]] = []
    pieces = []
    for name, flag in (("approach", approach), (f"trial {trial}", x_d), ("return", back)):
        guarded, ev = guard_reference(flag, nominal, t0_s=loop.time_s, dt_s=dt, where=name,
                                      limits=limits)
        events.extend(ev)
        res = loop.run(guarded)
        if loop.tripped:
            report = loop.trip_report() or {}
            raise PlayFault(f"the safety supervisor tripped at t = {report.get('t_s')} s: "
                            f"{report.get('name')} ({report.get('channel')}): "
                            f"{report.get('detail')}; nothing recorded",
                            report=report, source="twin play")
        pieces.append((guarded, res))
    n_a = approach.shape[1]
    t = (np.arange(sum(r.t_s.size for _, r in pieces)) - n_a) * dt
    cat = {name: np.concatenate([getattr(r, name) for _, r in pieces])
           for name in ("x_meas", "x_true", "r_true", "p_meas", "u")}
    x_d_rec = np.concatenate([g[0] for g, _ in pieces])
    signals = {"t": t, "x_d": x_d_rec, "x_meas": cat["x_meas"], "x_true": cat["x_true"],
               "r_true": cat["r_true"], "p_meas": cat["p_meas"], "u": cat["u"]}
    units = {"t": "s", "x_d": "m", "x_meas": "m", "x_true": "m", "r_true": "m",
             "p_meas": "Pa", "u": "1"}
    desc = {"t": "time from the first sample of the trial (negative: approach)",
            "x_d": "desired cylinder positions the controller followed (1, 2, 3)",
            "x_meas": "measured cylinder positions (encoders via T1^-1, position sensor)",
            "x_true": "TRUE cylinder positions (twin state)",
            "r_true": "TRUE end effector from home (LR, AP, CC), twin state",
            "p_meas": "measured chamber pressures, absolute (1A ... 3B)",
            "u": "valve inputs in [-1, 1] (1A ... 3B)"}
    trial_res = pieces[1][1]
    m = tracking_metrics(plan.r_ref, trial_res.r_true, plan.scored)
    true_metrics = {"rms_mm": m.rms_mm, "max_mm": m.max_mm, "rms_axis_mm": m.rms_axis_mm}
    assert trial_res.t_s.size == n
    return PlayResult(signals, units, desc, true_metrics, events, how)
