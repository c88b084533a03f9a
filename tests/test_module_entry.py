"""``python -m tumourmimic`` is the same command line as the ``tumourmimic`` script."""

import subprocess
import sys


def test_python_dash_m_runs_the_cli() -> None:
    out = subprocess.run([sys.executable, "-m", "tumourmimic", "--help"],
                         capture_output=True, text=True, check=False, timeout=120)
    assert out.returncode == 0, out.stderr
    for command in ("run", "motion", "twin", "identify", "study", "bench"):
        assert command in out.stdout


def test_python_dash_m_reports_a_bad_option_as_a_user_error() -> None:
    out = subprocess.run([sys.executable, "-m", "tumourmimic", "run", "--trials", "zero"],
                         capture_output=True, text=True, check=False, timeout=120)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert "--trials" in out.stderr
