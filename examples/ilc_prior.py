"""ILC's first gain (the Kalman prior) against the repeating share of the error, over seeds.

With the Kalman gain schedule the first learning gain is ``g_0 = pi_0 / (1 + pi_0)``, where
``pi_0`` is the prior ratio of the repeating to the non-repeating error variance; a
repeating share ``rho`` of the error energy gives ``g_0 = rho``. The shipped
``gamma = 0.5`` (norm-optimal ``w_d = w_e``) takes both parts as equally large. This
script runs ``--ilc off`` and both laws with a given first gain on a few seeds and both
periodic motions (10 trials each), and prints the mean RMS of trials 8-10 and
``repeatable_rms_mm`` per run and per setting (3D end-effector error of the twin's TRUE
state, shipped accuracy profile, default rig)::

    python3 examples/ilc_prior.py [--seeds 0-3] [--gains 0.5,0.25,0.08] [--motions default,fast]

The norm-optimal law gets ``w_d = w_e (1 / g_0 - 1)`` (``w_s = 0``): the same first step.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from valve_budget import NOMINAL, motion, parse_seeds, valve_map

from tumourmimic.experiment.runner import RunSettings, run_experiment
from tumourmimic.learning.norm_optimal import NormOptimalWeights
from tumourmimic.learning.session import ILCSettings


def one_run(ilc: str, gain: float | None, seed: int, motion_name: str, trials: int) -> dict:
    ilc_settings = None
    if gain is not None:
        ilc_settings = ILCSettings(gamma=gain,
                                   weights=NormOptimalWeights(change=1.0 / gain - 1.0))
    settings = RunSettings(controller="cascaded", ilc=ilc, trials=trials, seed=seed,
                           record=False, valve_map=valve_map(seed), ilc_settings=ilc_settings)
    res = run_experiment(motion(motion_name), NOMINAL, settings)
    rep = res.repeatable or {}
    nan = float("nan")
    return {"ilc": ilc, "gain": gain, "seed": seed, "motion": motion_name,
            "trials_8_10_mean_rms_mm": round(rep.get("repeatable_trials_mean_rms_mm", nan), 4),
            "repeatable_rms_mm": round(rep.get("repeatable_rms_mm", nan), 4),
            "complete": len(res.trials) == trials and not res.ended_by_fault}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-3")
    ap.add_argument("--gains", default="0.5,0.25,0.08")
    ap.add_argument("--motions", default="default,fast")
    ap.add_argument("--laws", default="heuristic,norm-optimal")
    ap.add_argument("--trials", type=int, default=10)
    args = ap.parse_args()
    seeds = parse_seeds(args.seeds)
    cases: list[tuple[str, float | None]] = [("off", None)]
    cases += [(law, float(g)) for law in args.laws.split(",") for g in args.gains.split(",")]
    rows = []
    for motion_name in args.motions.split(","):
        for ilc, gain in cases:
            for seed in seeds:
                r = one_run(ilc, gain, seed, motion_name, args.trials)
                rows.append(r)
                print(json.dumps(r), flush=True)
    for motion_name in args.motions.split(","):
        for ilc, gain in cases:
            sel = [r for r in rows if r["motion"] == motion_name and r["ilc"] == ilc
                   and r["gain"] == gain]
            print(json.dumps({"summary": True, "motion": motion_name, "ilc": ilc, "gain": gain,
                              "seeds": seeds,
                              "trials_8_10_mean_rms_mm": round(statistics.fmean(
                                  r["trials_8_10_mean_rms_mm"] for r in sel), 4),
                              "repeatable_rms_mm": round(statistics.fmean(
                                  r["repeatable_rms_mm"] for r in sel), 4)}), flush=True)


if __name__ == "__main__":
    main()
