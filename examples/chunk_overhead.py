"""What running the closed loop in chunks with a hook costs (wall time), and that it
changes no number.

Runs the same ``run_experiment`` (PID, ILC off, default motion, valve identification
not needed) without a hook, and with a no-op chunk hook at several chunk lengths, a few
times each, and prints the median wall time of the closed loop and the check that the
trial metrics are identical. Quote the figures with the machine's load (printed).

Usage::

    python3 examples/chunk_overhead.py [--trials 10] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from tumourmimic.experiment.runner import RunSettings, run_experiment
from tumourmimic.motion import SeppenwooldeModel
from tumourmimic.rig import load_rig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    nominal = load_rig()
    settings = RunSettings(controller="pid", ilc="off", trials=args.trials, record=False)
    motion = SeppenwooldeModel()
    run_experiment(motion, nominal, settings)  # warm up (numba cache load)
    reference = None
    print(f"load average before: {os.getloadavg()}")
    print("| chunk | median wall s | min | hook calls | metrics identical |")
    print("| --- | --- | --- | --- | --- |")
    for chunk_s in (None, 1.0, 0.1, 0.05, 0.01):
        walls, calls = [], [0]

        def hook(chunk, calls=calls):
            calls[0] += 1

        for _ in range(args.repeats):
            calls[0] = 0
            t0 = time.perf_counter()
            res = run_experiment(motion, nominal, settings,
                                 on_chunk=hook if chunk_s else None,
                                 chunk_s=chunk_s or 0.1)
            walls.append(time.perf_counter() - t0)
        metrics = [t.metrics.as_dict() for t in res.trials]
        reference = metrics if reference is None else reference
        print(f"| {chunk_s or 'none'} | {statistics.median(walls):.3f} | {min(walls):.3f} | "
              f"{calls[0]} | {metrics == reference} |")
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
