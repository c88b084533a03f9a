"""Run ``tumourmimic`` in a subprocess as a user would, and watch it from outside.

Used by the interrupt tests: the command's stderr is a pseudo-terminal, so click draws
its progress bar there (``running [###...]  2/401``) and a test can wait for a given
trial before it sends a signal, instead of guessing with sleeps. Every process is
bounded by a deadline and killed in :meth:`CliProcess.close`.
"""

from __future__ import annotations

import os
import pty
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO_SRC = Path(__file__).resolve().parents[2] / "src"


class CliProcess:
    """``python -m tumourmimic ARGS`` in its own session (so a signal can go to its group)."""

    def __init__(self, args: list[str], cwd: Path, *, deadline_s: float = 600.0):
        self.deadline = time.monotonic() + deadline_s
        env = {**os.environ, "PYTHONPATH": f"{REPO_SRC}{os.pathsep}"
               f"{os.environ.get('PYTHONPATH', '')}", "COLUMNS": "200"}
        self._master, slave = pty.openpty()
        self.proc = subprocess.Popen([sys.executable, "-m", "tumourmimic", *args], cwd=cwd,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=slave, env=env, start_new_session=True)
        os.close(slave)
        self.stderr = ""

    def _read(self, timeout: float) -> None:
        ready, _, _ = select.select([self._master], [], [], timeout)
        if ready:
            try:
                data = os.read(self._master, 65536)
            except OSError:  # the other side closed
                data = b""
            self.stderr += data.decode("utf-8", "replace")

    def left(self) -> float:
        return self.deadline - time.monotonic()

    def wait_for_progress(self, at_least: int) -> int:
        """Wait until the progress bar shows ``at_least`` steps done; the count shown."""
        while self.left() > 0:
            self._read(0.05)
            counts = [int(m) for m in re.findall(r"(\d+)/\d+", self.stderr)]
            if counts and max(counts) >= at_least:
                return max(counts)
            if self.proc.poll() is not None:
                raise AssertionError(f"the command ended first:\n{self.stderr}")
        raise AssertionError(f"no progress {at_least} in time:\n{self.stderr}")

    def wait_for(self, predicate, poll_s: float = 0.002) -> None:
        """Poll ``predicate()`` until it is true (the command still running)."""
        while self.left() > 0:
            if predicate():
                return
            if self.proc.poll() is not None:
                raise AssertionError(f"the command ended first:\n{self.stderr}")
            time.sleep(poll_s)
        raise AssertionError("the awaited state never came")

    def send(self, signum: int, *, group: bool = False) -> None:
        """Send ``signum`` to the command (``group``: to all its processes, as Ctrl-C does)."""
        if group:
            os.killpg(self.proc.pid, signum)
        else:
            self.proc.send_signal(signum)

    def finish(self) -> tuple[int, str, str]:
        """Wait for the end; ``(exit status, stdout, stderr)``."""
        out = b""
        while self.left() > 0:
            self._read(0.05)
            if self.proc.poll() is not None:
                break
        else:
            raise AssertionError(f"the command did not end in time:\n{self.stderr}")
        for _ in range(20):  # drain what is left on the terminal
            before = len(self.stderr)
            self._read(0.02)
            if len(self.stderr) == before:
                break
        if self.proc.stdout is not None:
            out = self.proc.stdout.read()
        return self.proc.returncode, out.decode(), self.stderr

    def children(self) -> list[int]:
        """Process ids of the command's direct children (Linux /proc)."""
        kids: list[int] = []
        task_dir = Path(f"/proc/{self.proc.pid}/task")
        try:
            for task in task_dir.iterdir():
                text = (task / "children").read_text()
                kids += [int(p) for p in text.split()]
        except OSError:
            pass
        return kids

    def close(self) -> None:
        """Kill the whole group if still running; release the terminal."""
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except OSError:
                pass
            self.proc.wait(timeout=30)
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        os.close(self._master)


def error_lines(stderr: str) -> list[str]:
    """The lines of stderr after the progress bar (carriage-return redraws dropped)."""
    lines = []
    for raw in stderr.replace("\r\n", "\n").split("\n"):
        line = raw.split("\r")[-1].strip()
        if line and not re.search(r"\d+/\d+", line) and line not in ("running", "study"):
            lines.append(line)
    return lines
