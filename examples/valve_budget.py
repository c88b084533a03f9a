"""Both controllers under the valve-duty budget: search, seed table and Pareto front.

The budget (the rig file's ``[valve_budget]``): on the worst valve, RMS of the command
above 20 Hz <= 0.15 and <= 50 full reversals per second. Every figure is the 3D
end-effector error of the twin's TRUE state, ``--ilc off``, default rig (mismatch and
sensor noise on), judged like ``tumourmimic run``.

Sub-commands::

    python3 examples/valve_budget.py search  --controller cascaded|pid [--evals 30]
    python3 examples/valve_budget.py seeds   [--trials 4] [--seeds 0-7] [--motion default|fast]
    python3 examples/valve_budget.py pareto  [--out docs/pareto.png] [--trials 3]
    python3 examples/valve_budget.py variants --variant 'NAME:field=value;field=value' ...
                                     [--seeds 0-7] [--motions default,fast] [--trials 2]

``search``: the same effort for both controllers: a coarse grid over the controller's
activity-setting parameters (3^3 points), then Nelder-Mead (``scipy.optimize``) from the
best grid point, on the tuning seeds 0 and 1 (2 trials each, default motion); the
objective is the mean 3D RMS plus a penalty of 1 mm per unit of relative excess over
either budget limit, so that no point outside the budget can win against one inside.

``variants``: one-at-a-time changes of the cascaded settings (SI field names of
:class:`~tumourmimic.control.parameters.CascadedParams`, values as Python literals, e.g.
``'ff:friction_feedforward=0.5;friction_stribeck=1.0'``; a variant named ``pid`` runs the
PID with the same settings file), each on the same seeds and motions; prints one JSON line
per run and a summary per variant: mean RMS over seeds 0-3 (search) and 4-7 (held out).

``pareto``: each controller swept along ONE knob that trades accuracy for valve activity
(cascaded: the pressure-loop time constant, the rest as shipped; PID: a common factor on
kp and kd), on the default and the
faster motion (``--period 2.5 --amplitude 2,5,16``); plots RMS against the command's RMS
above 20 Hz (worst valve), with the budget's limit marked.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from dataclasses import replace
from typing import Any

import numpy as np

from tumourmimic.control.parameters import ControllerParams, load_controller_params
from tumourmimic.experiment.runner import RunSettings, run_experiment
from tumourmimic.motion import make_model
from tumourmimic.rig import load_rig
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch

NOMINAL = load_rig()
BUDGET = NOMINAL.valve_budget
_MAPS: dict[int, Any] = {}


def motion(name: str):
    """The default motion or the faster one (``--period 2.5 --amplitude 2,5,16``)."""
    if name == "default":
        return make_model("seppenwoolde")
    if name == "fast":
        return make_model("seppenwoolde", tau_s=2.5, amplitude_mm=(2.0, 5.0, 16.0))
    raise SystemExit(f"valve_budget: unknown motion {name!r} (default, fast)")


def valve_map(seed: int):
    # identified once per seed on that seed's true rig, as tumourmimic run does
    if seed not in _MAPS:
        from tumourmimic.experiment.closed_loop import identify_on_twin
        true_rig = apply_mismatch(NOMINAL, ParameterMismatch(), seed)
        _MAPS[seed] = identify_on_twin(true_rig, NOMINAL, seed=seed).valve_map
    return _MAPS[seed]


def evaluate(controller: str, params: ControllerParams, seed: int, motion_name: str,
             trials: int, ilc: str = "off") -> dict[str, float]:
    """One run: mean RMS and worst max over the trials, the budget figures of the last."""
    settings = RunSettings(controller=controller, ilc=ilc, trials=trials, seed=seed,
                           controller_params=params, record=False,
                           valve_map=valve_map(seed) if controller == "cascaded" else None)
    res = run_experiment(motion(motion_name), NOMINAL, settings)
    if res.ended_by_fault or len(res.trials) < trials:
        # the supervisor tripped (an unstable setting): worse than any finished run
        return {"rms_mm": math.inf, "max_mm": math.inf, "hf_rms": math.inf,
                "reversals_per_s": math.inf, "within_budget": False, "trials_rms_mm": []}
    act = res.trials[-1].valve_activity or {}
    return {"rms_mm": statistics.fmean(t.metrics.rms_mm for t in res.trials),
            "max_mm": max(t.metrics.max_mm for t in res.trials),
            "hf_rms": act.get("hf_rms", math.nan),
            "reversals_per_s": act.get("reversals_per_s", math.nan),
            "within_budget": bool(act.get("within_budget", False)),
            "trials_rms_mm": [t.metrics.rms_mm for t in res.trials]}


def budget_excess(r: dict[str, float]) -> float:
    """Relative excess over the worse of the two budget limits (0 inside)."""
    return max(0.0, r["hf_rms"] / BUDGET.hf_rms_max - 1.0,
               r["reversals_per_s"] / BUDGET.reversals_per_s_max - 1.0)


# ------------------------------------------------------------------ search spaces
# name, low, high (log-spaced grid and log search for positive quantities)
SPACES: dict[str, list[tuple[str, float, float]]] = {
    # below ~ 110 Hz the observer with the LuGre model trips the supervisor (80 and
    # 100 Hz tried), so its range starts at 120 Hz
    "cascaded": [("outer_bandwidth_hz", 20.0, 45.0),
                 ("observer_bandwidth_hz", 120.0, 250.0),
                 ("pressure_time_constant_s", 2.5e-3, 8e-3)],
    # the damping of the position loop and the stiffness (mean chamber pressure) against
    # the stick-slip, with the pressure loop's speed that sets the valve activity; outer
    # and observer bandwidth as shipped
    "cascaded-damping": [("outer_damping", 1.0, 3.0),
                         ("pressure_time_constant_s", 3e-3, 12e-3),
                         ("pressure_level_pa", 0.8e5, 1.7e5)],
    "pid": [("kp_per_mm", 0.4, 2.4),
            ("kd_s_per_mm", 0.004, 0.06),
            ("derivative_filter_ms", 0.5, 8.0)],
}


#: What both searches start from besides the searched parameters: each controller's
#: accuracy settings with its own command-smoothing options of the valve-friendly
#: profile (cascaded: pressure observer 30 Hz and a valve inverse linear through zero
#: flow over 30 % of the range; PID: a linear band of 0.1 in its dead-band compensation).
SMOOTHING = {"cascaded": {"pressure_observer_hz": 30.0, "deadzone_linear_fraction": 0.3},
             "pid": {"deadband_width": 0.1}}


def with_point(controller: str, base: ControllerParams, x: np.ndarray,
               space: str | None = None) -> ControllerParams:
    names = [n for n, _, _ in SPACES[space or controller]]
    values = dict(zip(names, (float(v) for v in np.exp(x)), strict=True))
    if controller == "cascaded":
        # the spool is not inverted: the second pole of the pressure loop stays at the
        # spool's own lag (or at T_p when that is faster)
        lag = NOMINAL.valves[0].spool_lag_s
        values["spool_pole_s"] = min(lag, values["pressure_time_constant_s"])
        return base.with_cascaded(**SMOOTHING["cascaded"], **values)
    pid = {"kp_per_m": (values["kp_per_mm"] * 1e3,) * 3,
           "kd_s_per_m": (values["kd_s_per_mm"] * 1e3,) * 3,
           "derivative_filter_s": values["derivative_filter_ms"] * 1e-3}
    return base.with_pid(**SMOOTHING["pid"], **pid)


def search(controller: str, evals: int, seeds: list[int], trials: int,
           base: ControllerParams, space_name: str | None = None) -> None:
    from itertools import product

    from scipy.optimize import minimize
    space = SPACES[space_name or controller]
    lo = np.log([s[1] for s in space])
    hi = np.log([s[2] for s in space])
    log: list[tuple[list[float], float, dict[str, float]]] = []

    def objective(x: np.ndarray) -> float:
        x = np.clip(x, lo, hi)
        p = with_point(controller, base, x, space_name)
        runs = [evaluate(controller, p, s, "default", trials) for s in seeds]
        r = {k: statistics.fmean(run[k] for run in runs) for k in ("rms_mm", "hf_rms")}
        r["reversals_per_s"] = max(run["reversals_per_s"] for run in runs)
        r["hf_rms"] = max(run["hf_rms"] for run in runs)
        r["max_mm"] = max(run["max_mm"] for run in runs)
        j = r["rms_mm"] + 1.0 * budget_excess(r)
        if not math.isfinite(j):
            j = 10.0
        log.append((list(np.exp(x)), j, r))
        print(json.dumps({"point": dict(zip([s[0] for s in space], np.exp(x).round(6).tolist(),
                                            strict=True)),
                          "objective": round(j, 5), **{k: round(v, 5) for k, v in r.items()}}),
              flush=True)
        return j

    grid = [lo + (hi - lo) * np.array(f) for f in product((0.0, 0.5, 1.0), repeat=len(space))]
    t0 = time.perf_counter()
    scores = [objective(g) for g in grid]
    best = grid[int(np.argmin(scores))]
    left = max(0, evals - len(grid))
    if left:
        step = 0.15 * (hi - lo)
        simplex = np.array([best] + [best + step * np.eye(len(space))[i]
                                     for i in range(len(space))])
        minimize(objective, best, method="Nelder-Mead",
                 options={"maxfev": left, "initial_simplex": simplex, "xatol": 1e-3,
                          "fatol": 1e-5})
    best_point, best_j, best_r = min(log, key=lambda e: e[1])
    print(json.dumps({"controller": controller, "evaluations": len(log), "seeds": seeds,
                      "trials": trials, "wall_s": round(time.perf_counter() - t0, 1),
                      "best": dict(zip([s[0] for s in space], best_point, strict=True)),
                      "objective": best_j, **best_r}), flush=True)


def seeds_table(params: ControllerParams, trials: int, seeds: list[int], motion_name: str,
                controllers: list[str]) -> None:
    for controller in controllers:
        for seed in seeds:
            r = evaluate(controller, params, seed, motion_name, trials)
            print(json.dumps({"controller": controller, "motion": motion_name, "seed": seed,
                              **{k: (round(v, 5) if isinstance(v, float) else v)
                                 for k, v in r.items() if k != "trials_rms_mm"}}), flush=True)


def parse_variant(text: str, base: ControllerParams) -> tuple[str, str, ControllerParams]:
    """``NAME:field=value;...`` -> (name, controller, settings); ``pid`` is the PID."""
    import ast
    name, _, body = text.partition(":")
    if name == "pid":
        return name, "pid", base
    changes = {}
    for item in filter(None, body.split(";")):
        key, _, value = item.partition("=")
        changes[key.strip()] = ast.literal_eval(value.strip())
    return name, "cascaded", base.with_cascaded(**changes) if changes else base


def variants(specs: list[str], trials: int, seeds: list[int], motions: list[str],
             base: ControllerParams) -> None:
    summary = []
    for spec in specs:
        name, controller, params = parse_variant(spec, base)
        for motion_name in motions:
            runs = []
            for seed in seeds:
                r = evaluate(controller, params, seed, motion_name, trials)
                runs.append((seed, r))
                print(json.dumps({"variant": name, "motion": motion_name, "seed": seed,
                                  **{k: (round(v, 5) if isinstance(v, float) else v)
                                     for k, v in r.items() if k != "trials_rms_mm"}}),
                      flush=True)

            def mean(group: list[int], runs: list = runs) -> float:
                vals = [r["rms_mm"] for s, r in runs if s in group]
                return round(statistics.fmean(vals), 4) if vals else math.nan
            summary.append({"variant": name, "motion": motion_name,
                            "rms_seeds_0_3": mean([0, 1, 2, 3]),
                            "rms_seeds_4_7": mean([4, 5, 6, 7]),
                            "worst_max_mm": round(max(r["max_mm"] for _, r in runs), 3),
                            "worst_hf_rms": round(max(r["hf_rms"] for _, r in runs), 3),
                            "worst_reversals_per_s": max(r["reversals_per_s"] for _, r in runs),
                            "within_budget": sum(bool(r["within_budget"]) for _, r in runs),
                            "runs": len(runs)})
    for row in summary:
        print(json.dumps({"summary": True, **row}), flush=True)


# ------------------------------------------------------------------ Pareto front
def pareto_points(controller: str, base: ControllerParams) -> list[tuple[str, ControllerParams]]:
    """Settings along one activity knob, from quiet to busy (the shipped point included)."""
    out = []
    if controller == "cascaded":
        lag = NOMINAL.valves[0].spool_lag_s
        for tp_ms in (11.0, 8.0, 6.0, 4.47, 3.3, 2.5):
            tp = tp_ms * 1e-3
            out.append((f"T_p {tp_ms:g} ms", base.with_cascaded(pressure_time_constant_s=tp,
                                                                 spool_pole_s=min(lag, tp))))
    else:
        p = base.pid
        for f in (0.4, 0.6, 1.0, 1.4, 2.0, 2.8):  # kp, kd scaled together
            out.append((f"kp, kd x {f:g}",
                        base.with_pid(kp_per_m=tuple(v * f for v in p.kp_per_m),
                                      kd_s_per_m=tuple(v * f for v in p.kd_s_per_m))))
    return out


def pareto(out: str, trials: int, seed: int, base: ControllerParams,
           pid_extra: ControllerParams | None = None,
           pid_extra_label: str = "pid (other)") -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    results: dict[tuple[str, str], list[dict[str, Any]]] = {}
    # a second PID family (another [pid] table) swept the same way
    families = [("cascaded", "cascaded", base), ("pid", "pid", base)]
    if pid_extra is not None:
        families.append((pid_extra_label, "pid", pid_extra))
    for motion_name in ("default", "fast"):
        for family, controller, fam_base in families:
            rows = []
            for label, params in pareto_points(controller, fam_base):
                r = evaluate(controller, params, seed, motion_name, trials)
                r["label"] = label
                rows.append(r)
                print(json.dumps({"motion": motion_name, "controller": family,
                                  "label": label,
                                  **{k: (round(v, 5) if isinstance(v, float) else v)
                                     for k, v in r.items() if k != "trials_rms_mm"}}),
                      flush=True)
            results[(motion_name, family)] = rows
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), constrained_layout=True)
    titles = {"default": "default motion (4 s; 2/4/12 mm)",
              "fast": "faster motion (2.5 s; 2/5/16 mm)"}
    for ax, motion_name in zip(axes, ("default", "fast"), strict=True):
        for (family, _, _), style in zip(families, ("o-", "s--", "^:"), strict=False):
            rows = [r for r in results[(motion_name, family)] if math.isfinite(r["rms_mm"])]
            ax.plot([r["hf_rms"] for r in rows], [r["rms_mm"] for r in rows], style,
                    label=family)
        ax.axvline(BUDGET.hf_rms_max, color="grey", lw=1)
        ax.text(BUDGET.hf_rms_max, ax.get_ylim()[1], " budget", va="top", color="grey")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("valve command RMS above 20 Hz (worst valve)")
        ax.set_ylabel("3D RMS error, mm (true state)")
        ax.set_title(titles[motion_name])
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle(f"ILC off, seed {seed}, mean of {trials} trials")
    fig.savefig(out, dpi=110)
    print(f"wrote {out}", file=sys.stderr)


def parse_seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("search")
    s.add_argument("--controller", choices=("cascaded", "pid"), required=True)
    s.add_argument("--evals", type=int, default=30)
    s.add_argument("--seeds", default="0,1")
    s.add_argument("--trials", type=int, default=2)
    s.add_argument("--space", default=None, choices=sorted(SPACES),
                   help="search space (default: the controller's own)")
    t = sub.add_parser("seeds")
    t.add_argument("--trials", type=int, default=4)
    t.add_argument("--seeds", default="0-7")
    t.add_argument("--motion", default="default")
    t.add_argument("--controllers", default="cascaded,pid")
    p = sub.add_parser("pareto")
    p.add_argument("--out", default="docs/pareto.png")
    p.add_argument("--trials", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--pid-extra", default=None,
                   help="controller TOML whose [pid] is swept as a second PID curve")
    p.add_argument("--pid-extra-label", default="pid (other)")
    v = sub.add_parser("variants")
    v.add_argument("--variant", action="append", required=True,
                   help="NAME:field=value;field=value (SI field names; 'base:' = as shipped)")
    v.add_argument("--trials", type=int, default=2)
    v.add_argument("--seeds", default="0-7")
    v.add_argument("--motions", default="default,fast")
    for q in (s, t, p, v):
        q.add_argument("--controller-config", default=None,
                       help="controller TOML (the shipped one when omitted)")
    args = parser.parse_args()
    base = load_controller_params(args.controller_config)
    if args.cmd == "search":
        if args.space and not args.space.startswith(args.controller):
            raise SystemExit(f"valve_budget: space {args.space!r} is not one of "
                             f"{args.controller}'s")
        search(args.controller, args.evals, parse_seeds(args.seeds), args.trials, base,
               args.space)
    elif args.cmd == "seeds":
        seeds_table(base, args.trials, parse_seeds(args.seeds), args.motion,
                    args.controllers.split(","))
    elif args.cmd == "variants":
        variants(args.variant, args.trials, parse_seeds(args.seeds), args.motions.split(","),
                 base)
    else:
        extra = load_controller_params(args.pid_extra) if args.pid_extra else None
        pareto(args.out, args.trials, args.seed, base, extra, args.pid_extra_label)


if __name__ == "__main__":
    main()
    _ = replace
