"""Minimum wall time of the compiled closed loop (no ILC) over a 30 s reference (7 runs),
and of a whole 10-trial run (heuristic ILC, nothing recorded; 3 runs), on the bench's own
set-up; one JSON line. The tree under test is the one on PYTHONPATH
(``examples/loop_bench_pair.sh`` runs two commits alternately)."""

import json
import time
from dataclasses import replace

from tumourmimic.experiment import bench as b
from tumourmimic.experiment.closed_loop import ClosedLoop
from tumourmimic.experiment.runner import RunSettings, run_experiment

setup = b.make_setup(0)
ref = b.reference_flag(setup, 30.0)
loop = ClosedLoop(setup.true_rig, b._controller(setup), seed=0)
loop.run(ref[:, :2000])  # compile / load the cache
walls = []
for _ in range(7):
    loop = ClosedLoop(setup.true_rig, b._controller(setup), seed=0)
    t0 = time.perf_counter()
    loop.run(ref)
    walls.append(time.perf_counter() - t0)
base = RunSettings(controller="cascaded", ilc="heuristic", trials=10, seed=0,
                   controller_params=setup.params, valve_map=setup.valve_map, record=False)
run_experiment(setup.motion, setup.nominal, replace(base, trials=2))
runs = []
for _ in range(3):
    t0 = time.perf_counter()
    r = run_experiment(setup.motion, setup.nominal, base)
    runs.append(time.perf_counter() - t0)
print(json.dumps({"loop_min_s": min(walls), "loop_all": walls, "run_min_s": min(runs),
                  "run_all": runs, "simulated_s": r.simulated_s}))
