"""The command line starts without the heavy libraries: `--help` needs none of them.

numpy, scipy, numba, matplotlib and h5py are imported by a command when it runs, not when
the CLI is built; the test runs in a fresh interpreter, as a user's shell does.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("numpy", "scipy", "numba", "matplotlib", "h5py")

_PROBE = """
import sys
from tumourmimic.cli import main
try:
    main(sys.argv[1:], prog_name="tumourmimic")
except SystemExit as stop:
    assert stop.code == 0, stop.code
print("heavy:" + ",".join(m for m in {heavy!r} if m in sys.modules))
"""


def _heavy_after(args: list[str]) -> list[str]:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")}
    out = subprocess.run([sys.executable, "-c", _PROBE.format(heavy=HEAVY), *args],
                         capture_output=True, text=True, env=env, timeout=120, check=True)
    last = out.stdout.strip().splitlines()[-1]
    assert last.startswith("heavy:"), out.stdout
    return [m for m in last.removeprefix("heavy:").split(",") if m]


@pytest.mark.parametrize("args", [["--help"], ["run", "--help"], ["report", "--help"],
                                  ["plan", "--help"], ["twin", "play", "--help"]])
def test_help_imports_no_heavy_library(args: list[str]) -> None:
    assert _heavy_after(args) == []


def test_probe_sees_a_heavy_import() -> None:
    # the probe itself can fail: a command that runs does import numpy
    assert "numpy" in _heavy_after(["motion", "seppenwoolde", "--json"])
