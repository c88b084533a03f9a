"""Machine instructions of the bench's own set-up (:mod:`tumourmimic.experiment.bench`),
counted by valgrind's callgrind; one JSON line.

    python3 examples/loop_instructions.py loop|run [REPEATS]

``loop``: the compiled closed loop (no ILC) over a 30 s reference; ``run``: a whole
10-trial run (heuristic ILC, nothing recorded). The script re-runs itself under
``valgrind --tool=callgrind --instr-atstart=no``; after a warm-up (imports, numba cache, a
short loop and a 2-trial run) it switches the counting on with callgrind's client request
(``CALLGRIND_START_INSTRUMENTATION``, from a two-line C library compiled here with gcc and
valgrind's ``callgrind.h``; it takes effect at once, where ``callgrind_control`` is only
noticed some unknown time later), runs the measured part ``REPEATS`` times (default 1),
and switches it off. The tree under test
is the one on PYTHONPATH (``examples/instruction_count_pair.sh`` runs two commits).

Unlike a wall time, the count does not depend on what else the machine is doing (valgrind
runs the program on one simulated core): two commits can be compared to a fraction of a
per cent on a busy machine. It counts instructions, not cache misses or mispredicted
branches, so it shows where work was added or removed, not every cause of a change in wall
time (``examples/loop_bench_pair.sh`` times the same set-up).
"""

import json
import os
import subprocess
import sys
import tempfile

CHILD = "--counted-child"

#: One thread everywhere and a fixed hash seed: an idle BLAS or OpenMP worker spins for a
#: while after each call, and under valgrind those spins are counted too (seen as counts
#: of the same loop from 9 to 41 billion instructions with the default threads).
_ONE_THREAD = {"PYTHONHASHSEED": "0", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
               "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}

_SWITCH_C = """#include <valgrind/callgrind.h>
void counting_on(void) { CALLGRIND_START_INSTRUMENTATION; }
void counting_off(void) { CALLGRIND_STOP_INSTRUMENTATION; }
"""


def _switch(tmp: str):
    """ctypes handle of the two client requests, compiled into ``tmp``."""
    import ctypes

    src, lib = os.path.join(tmp, "switch.c"), os.path.join(tmp, "switch.so")
    with open(src, "w") as f:
        f.write(_SWITCH_C)
    subprocess.run(["gcc", "-O1", "-shared", "-fPIC", src, "-o", lib], check=True)
    return ctypes.CDLL(lib)


def _count_in_child(mode: str, repeats: int) -> int:
    """Run this script under callgrind and return the instructions counted."""
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "callgrind.out")
        subprocess.run(["valgrind", "--tool=callgrind", "--instr-atstart=no",
                        f"--callgrind-out-file={out}", sys.executable, __file__, mode,
                        str(repeats), CHILD],
                       check=True, capture_output=True,
                       env={**os.environ, **_ONE_THREAD})
        with open(out) as f:
            for line in f:
                if line.startswith("totals:"):
                    return int(line.split()[1])
    raise RuntimeError(f"no totals line in {out}")


def _measured(mode: str, repeats: int) -> None:
    from dataclasses import replace

    from tumourmimic.experiment import bench as b
    from tumourmimic.experiment.closed_loop import ClosedLoop
    from tumourmimic.experiment.runner import RunSettings, run_experiment

    tmp = tempfile.mkdtemp()
    switch = _switch(tmp)
    setup = b.make_setup(0)
    ref = b.reference_flag(setup, 30.0)
    ClosedLoop(setup.true_rig, b._controller(setup), seed=0).run(ref[:, :2000])
    base = RunSettings(controller="cascaded", ilc="heuristic", trials=10, seed=0,
                       controller_params=setup.params, valve_map=setup.valve_map,
                       record=False)
    run_experiment(setup.motion, setup.nominal, replace(base, trials=2))
    switch.counting_on()
    for _ in range(repeats):
        if mode == "loop":
            ClosedLoop(setup.true_rig, b._controller(setup), seed=0).run(ref)
        else:
            run_experiment(setup.motion, setup.nominal, base)
    switch.counting_off()


if __name__ == "__main__":
    mode = sys.argv[1]
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 1
    if mode not in ("loop", "run"):
        raise SystemExit(f"mode: {mode!r} is not one of loop, run")
    if CHILD in sys.argv:
        _measured(mode, repeats)
    else:
        n = _count_in_child(mode, repeats)
        print(json.dumps({"mode": mode, "repeats": repeats, "instructions": n}))
