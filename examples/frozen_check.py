"""The supervisor's frozen-pressure check on the twin: false alarms and detection delays.

For each mismatch seed and controller: healthy runs WITHOUT sensor noise (3 trials of the
default motion, of a 2 s period and of the faster motion) must not trip; a pressure freeze
(sensor noise on) of chambers 1A, 2B and 3A at 5.0, 5.6 and 6.3 s into the run (lead-in
4 s) is detected, and the delay is printed. Prints one line per case and a summary.

    python3 examples/frozen_check.py --seeds 0,1
"""

from __future__ import annotations

import argparse
import statistics

from tumourmimic.experiment.closed_loop import identify_on_twin
from tumourmimic.experiment.runner import RunSettings, run_experiment
from tumourmimic.motion import SeppenwooldeModel
from tumourmimic.rig import load_rig
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch
from tumourmimic.twin.faults import parse_fault

MOTIONS = {"default": SeppenwooldeModel(), "period 2 s": SeppenwooldeModel(tau_s=2.0),
           "faster": SeppenwooldeModel(tau_s=2.5, amplitude_mm=(2.0, 5.0, 16.0))}
CHAMBERS = ("1A", "2B", "3A")
ONSETS_S = (5.0, 5.6, 6.3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1", help="mismatch seeds, comma-separated")
    seeds = [int(s) for s in ap.parse_args().seeds.split(",")]
    nominal = load_rig()
    false_trips, healthy = 0, 0
    delays: dict[str, list[float]] = {"cascaded": [], "pid": []}
    for seed in seeds:
        true_rig = apply_mismatch(nominal, ParameterMismatch(), seed)
        vmap = identify_on_twin(true_rig, nominal, seed=seed).valve_map
        for ctrl in ("cascaded", "pid"):
            for name, motion in MOTIONS.items():
                res = run_experiment(motion, nominal, RunSettings(
                    controller=ctrl, trials=3, seed=seed, valve_map=vmap,
                    sensor_noise=False))
                fault = res.summary()["fault"]
                healthy += 1
                false_trips += fault is not None
                print(f"seed {seed} {ctrl} {name}, no noise: "
                      f"{'FALSE TRIP ' + str(fault['detected']) if fault else 'no trip'}",
                      flush=True)
            for ch in CHAMBERS:
                for onset in ONSETS_S:
                    res = run_experiment(SeppenwooldeModel(), nominal, RunSettings(
                        controller=ctrl, trials=1, seed=seed, valve_map=vmap,
                        faults=(parse_fault(f"pressure-freeze:{ch}@{onset}"),)))
                    fault = res.summary()["fault"]
                    det = fault["detected"]
                    delay = fault["detection_delay_s"] if det else float("nan")
                    delays[ctrl].append(delay)
                    print(f"seed {seed} {ctrl} freeze {ch}@{onset} s: "
                          f"{det['name'] if det else 'NOT DETECTED'}, delay {delay:.3f} s",
                          flush=True)
    print(f"healthy noiseless runs: {false_trips} of {healthy} tripped")
    for ctrl, d in delays.items():
        # an undetected freeze is a NaN: counted apart, since NaN has no place in an order
        found = [x for x in d if x == x]
        missed = len(d) - len(found)
        if not found:
            print(f"{ctrl}: no freeze detected ({len(d)} cases)")
            continue
        print(f"{ctrl}: freeze detected after median {statistics.median(found) * 1e3:.0f} ms, "
              f"max {max(found) * 1e3:.0f} ms ({len(found)} of {len(d)} cases detected"
              f"{f', {missed} NOT DETECTED' if missed else ''})")


if __name__ == "__main__":
    main()
