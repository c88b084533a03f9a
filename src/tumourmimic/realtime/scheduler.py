"""Wall-clock pacing for a 1 kHz loop in Python: sleep most of the wait, spin the rest.

``time.sleep`` wakes up late by tens of microseconds (more on a loaded machine), a pure
busy-wait burns a core and, in a threaded program, holds the interpreter lock. The hybrid
wait sleeps (releasing the lock) until :data:`SPIN_S` before the deadline and spins from
there on ``time.perf_counter``. :func:`claim_realtime` moves the calling thread to a core
of its own where one is free and asks for ``SCHED_FIFO`` where the user may; where not, it
skips that quietly and says so in its return value.
"""

from __future__ import annotations

import os
import time

#: The last stretch before a deadline is spun, not slept, s.
SPIN_S = 250e-6

clock = time.perf_counter


def wait_until(deadline: float, spin_s: float = SPIN_S) -> float:
    """Return at ``deadline`` (``perf_counter`` seconds) or just after it; the time then."""
    now = clock()
    rest = deadline - now - spin_s
    if rest > 0.0:
        time.sleep(rest)
    now = clock()
    while now < deadline:
        now = clock()
    return now


def claim_realtime(priority: int = 10, core: int = -1) -> dict[str, object]:
    """Pin the calling thread to one core and ask for SCHED_FIFO; what was granted.

    ``core`` indexes the cores the process may use (-1: the last; the I/O box takes the
    first, the host's loop the last, so that on a two-core machine each has its own).
    Pinning happens only where there are at least two cores. Returns ``{"cpu": int or
    None, "sched_fifo": bool}``. Nothing is raised: a machine or user without the rights
    keeps the normal scheduler. The waits of :func:`wait_until` sleep most of the cycle,
    so a SCHED_FIFO loop leaves its core to others most of the time.
    """
    granted: dict[str, object] = {"cpu": None, "sched_fifo": False}
    try:
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) > 1:
            os.sched_setaffinity(0, {cpus[core]})
            granted["cpu"] = cpus[core]
    except (AttributeError, OSError):
        pass
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        granted["sched_fifo"] = True
    except (AttributeError, OSError, PermissionError):
        pass
    return granted


def percentiles_us(values_s, scale: float = 1e6) -> dict[str, float | None]:
    """``{"p50", "p99", "max"}`` of a sequence of seconds, in µs (None when empty)."""
    import numpy as np

    v = np.asarray(values_s, dtype=float)
    if v.size == 0:
        return {"p50": None, "p99": None, "max": None}
    v = v * scale
    return {"p50": round(float(np.percentile(v, 50)), 1),
            "p99": round(float(np.percentile(v, 99)), 1),
            "max": round(float(v.max()), 1)}
