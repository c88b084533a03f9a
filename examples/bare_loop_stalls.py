"""How often does this machine hold a bare 1 kHz loop off its core?

A Python busy-wait loop at 1 kHz on one pinned core (no UDP, no controller, the garbage
collector off) records how late each tick is. A stall of ``X`` ms makes about ``X``
consecutive late ticks; the real-time runner trips on three late cycles in a row, so the
count of stalls of 3 ms or more per minute bounds what any 1 kHz loop can reach here::

    python3 examples/bare_loop_stalls.py [--cpu 1] [--seconds 30] [--fifo]

``--fifo`` asks for SCHED_FIFO: a task that spins a whole second then meets the kernel's
real-time throttling (``/proc/sys/kernel/sched_rt_runtime_us`` of
``sched_rt_period_us``), which stops it for the rest of each period. Run one per core at
the same time to load both.
"""

from __future__ import annotations

import argparse
import gc
import os
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cpu", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--fifo", action="store_true")
    args = ap.parse_args()
    gc.disable()
    os.sched_setaffinity(0, {args.cpu})
    fifo = False
    if args.fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
            fifo = True
        except PermissionError:
            pass
    period = 1e-3
    n = int(args.seconds / period)
    late_us = [0.0] * n
    tick = time.perf_counter() + period
    for i in range(n):
        while time.perf_counter() < tick:
            pass
        late_us[i] = (time.perf_counter() - tick) * 1e6
        tick += period
    ordered = sorted(late_us)
    streaks = run = 0
    for late in late_us:
        run = run + 1 if late > 1000.0 else 0
        streaks += run == 3
    print(f"cpu {args.cpu}, SCHED_FIFO {fifo}, load {os.getloadavg()[0]:.2f}, {n} ticks: "
          f"lateness p50 {ordered[n // 2]:.1f} us, p99 {ordered[int(n * 0.99)]:.1f} us, "
          f"max {ordered[-1]:.0f} us; late > 100 us: {sum(t > 100 for t in late_us)}, "
          f"> 1 ms: {sum(t > 1000 for t in late_us)}, > 3 ms: {sum(t > 3000 for t in late_us)}; "
          f"runs of 3 ticks late by > 1 ms: {streaks}")


if __name__ == "__main__":
    main()
