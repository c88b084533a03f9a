"""Every compiled kernel of a whole run, recompiled with numba's bounds checks on.

numba does not check array indices by default: a kernel that reads past an array's end
reads whatever memory lies there, and the run goes on with a value that changes from run
to run. Here the default run (cascaded, valve identification, heuristic ILC) and a PID
run go through the supervisor, the controllers, the twin and the learner in a subprocess
with ``NUMBA_BOUNDSCHECK=1`` and an empty cache, so that every kernel is compiled with the
checks; an out-of-bounds index raises ``IndexError`` there.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
SCRIPT = """
from tumourmimic.experiment.runner import RunSettings, run_experiment
from tumourmimic.motion import SeppenwooldeModel
from tumourmimic.rig import load_rig
nominal = load_rig()
for controller, ilc in (("cascaded", "heuristic"), ("pid", "off")):
    res = run_experiment(SeppenwooldeModel(), nominal, RunSettings(
        controller=controller, ilc=ilc, trials=2, record=False))
    assert res.trip is None and len(res.trials) == 2, (controller, res.summary()["fault"])
print("ok")
"""


@pytest.mark.slow
def test_a_whole_run_reads_no_array_out_of_bounds(tmp_path):
    env = {**os.environ, "NUMBA_BOUNDSCHECK": "1", "NUMBA_CACHE_DIR": str(tmp_path),
           "PYTHONPATH": str(SRC) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    res = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                         text=True, timeout=900)
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]
