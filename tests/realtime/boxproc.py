"""Start ``tumourmimic twin serve`` in a child process for a test, and always stop it."""

from __future__ import annotations

import contextlib
import os
import selectors
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

SRC = str(Path(__file__).resolve().parents[2] / "src")
#: Startup can be slow on a loaded machine (imports, loading compiled kernels).
START_TIMEOUT_S = 120.0


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = SRC + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _read_line(proc: subprocess.Popen, timeout_s: float) -> str:
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    end = time.monotonic() + timeout_s
    line = b""
    while not line.endswith(b"\n"):
        rest = end - time.monotonic()
        if rest <= 0 or proc.poll() is not None:
            raise RuntimeError(f"twin serve did not start: {line!r}, "
                               f"stderr {proc.stderr.read() if proc.poll() is not None else ''}")
        if sel.select(rest):
            chunk = os.read(proc.stdout.fileno(), 1)
            if not chunk:
                continue
            line += chunk
    return line.decode()


@contextlib.contextmanager
def serve(*args: str) -> Iterator[tuple[str, subprocess.Popen]]:
    """``(url, process)`` of a box on 127.0.0.1, port 0; killed on exit whatever happens."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "tumourmimic", "twin", "serve", "--host", "127.0.0.1",
         "--port", "0", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=child_env())
    try:
        line = _read_line(proc, START_TIMEOUT_S)
        assert line.startswith("listening on udp://127.0.0.1:"), line
        yield line.split()[-1], proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
        proc.stdout.close()
        proc.stderr.close()
