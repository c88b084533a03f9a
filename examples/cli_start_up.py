"""How long the command line takes to start: ``tumourmimic --help`` and ``run --help``.

Each command runs in a fresh interpreter, several times; the script prints the median
wall time and the median CPU time (user + system of the child, less disturbed by other
jobs on the machine than the wall time), the machine's load, and which heavy libraries
the start-up imported (none is needed to show the help).

Usage::

    python3 examples/cli_start_up.py [--repeats 7] [--src DIR]

``--src`` names the ``src`` folder of the tree to measure (default: this repository's),
so that two trees can be compared on the same machine one after the other.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

HEAVY = ("numpy", "scipy", "numba", "matplotlib", "h5py")
COMMANDS = (["--help"], ["run", "--help"])

_PROBE = "\n".join([
    "import sys, runpy",
    "sys.argv = ['tumourmimic'] + sys.argv[1:]",
    "try:",
    "    runpy.run_module('tumourmimic', run_name='__main__')",
    "except SystemExit:",
    "    pass",
    f"sys.stderr.write('heavy:' + ','.join(m for m in {HEAVY!r} if m in sys.modules) + '\\n')",
])


def _once(args: list[str], env: dict[str, str]) -> tuple[float, float, str]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _PROBE, *args], env=env, check=True,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    heavy = out.stderr.strip().splitlines()[-1].removeprefix("heavy:")
    return wall, cpu, heavy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--src", type=Path, default=Path(__file__).resolve().parents[1] / "src")
    args = parser.parse_args()
    env = {**os.environ, "PYTHONPATH": str(args.src.resolve())}
    print(f"tree {args.src}, load {os.getloadavg()[0]:.2f} at the start")
    for command in COMMANDS:
        runs = [_once(command, env) for _ in range(args.repeats)]
        wall = statistics.median(r[0] for r in runs)
        cpu = statistics.median(r[1] for r in runs)
        print(f"tumourmimic {' '.join(command)}: median wall {wall:.2f} s, CPU {cpu:.2f} s "
              f"({args.repeats} runs); heavy libraries imported: {runs[-1][2] or 'none'}")
    print(f"load {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
