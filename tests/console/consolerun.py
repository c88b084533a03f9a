"""Drive a console run through the worker API (:class:`LiveRun`), as the pages do."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from tumourmimic.console.worker import LiveRun

#: Upper bound of one console run in a test (a loaded 2-core machine is slow).
RUN_TIMEOUT_S = 600.0


def wait_for(live: LiveRun, pred: Callable[[dict[str, Any]], bool], timeout_s: float,
             what: str) -> dict[str, Any]:
    """Poll the shared run state until ``pred(snapshot)``; fail after ``timeout_s``."""
    end = time.monotonic() + timeout_s
    while True:
        s = live.state.snapshot()
        if pred(s):
            return s
        if time.monotonic() > end:
            raise AssertionError(f"gave up waiting for {what}; status {s['status']!r}, "
                                 f"error {s['error']!r}, banner {s['banner']!r}")
        time.sleep(0.02)


def finish(live: LiveRun) -> dict[str, Any]:
    """Wait until the run's worker has ended and the reader has taken its last message."""
    s = wait_for(live, lambda s: not s["running"], RUN_TIMEOUT_S, "the end of the run")
    live._proc.join(30)
    assert not live._proc.is_alive(), "the run's worker process is still alive"
    assert live._reader is not None
    live._reader.join(30)
    assert not live._reader.is_alive()
    return s
