"""A console run on a paced I/O box: `console --io` against `tumourmimic twin serve`.

    python3 examples/console_paced_box.py [--runs 3] [--trials 2] [--speed 1]

Per run: a paced box (`twin serve --seed 0`, its own process, port 0) and a console run
through the worker API the console's pages use (sin, 2 s period, cascaded controller,
heuristic ILC, the nominal valve map), with the display speed `--speed` (the console must
not pace a wall-clock box again: the live data then keep up with the box whatever the
speed). Prints per run how it ended, the wall time from the first to the last live chunk
against the simulated time they span, the display lag of the last chunk, the `realtime`
figures (deadline misses, cycle jitter p99, lost frames) and the machine's load before and
after: quote it with the figures. Every process is stopped at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "tests" / "realtime"))


def _load() -> str:
    return "/".join(f"{v:.2f}" for v in os.getloadavg())


def one_run(trials: int, speed: float, valves: str, out: Path) -> dict:
    from boxproc import serve

    from tumourmimic.console.worker import LiveRun, RunRequest

    load0 = _load()
    with serve("--seed", "0") as (url, _box):
        live = LiveRun()
        live.start(RunRequest(source="sin", motion_opts={"period": "2"}, trials=trials,
                              speed=speed, out_dir=str(out), io_url=url, valves_path=valves))
        first = None  # (wall, simulated time) of the first and the last live chunk seen
        last = None
        while live.busy or live.state.running:
            s = live.state.snapshot()
            if s["history"] is not None and s["status"] == "running":
                point = (time.monotonic(), float(s["history"]["t"][-1]), s["lag_s"])
                first = first or point
                last = point
            time.sleep(0.05)
        s = live.state.snapshot()
    summary = s["summary"] or {}
    rt = summary.get("realtime") or {}
    return {
        "ended": s["banner"] or s["error"] or "complete",
        "trials_done": len(summary.get("trials") or []),
        "live_wall_s": round(last[0] - first[0], 2) if first and last else None,
        "live_simulated_s": round(last[1] - first[1], 2) if first and last else None,
        "last_lag_ms": round(last[2] * 1e3) if last and last[2] is not None else None,
        "mode": rt.get("mode"), "cycles": rt.get("cycles"),
        "deadline_misses": rt.get("deadline_misses"), "lost_frames": rt.get("lost_frames"),
        "jitter_p99_us": (rt.get("cycle_jitter_us") or {}).get("p99"),
        "scheduler": rt.get("scheduler"),
        "load_before": load0, "load_after": _load(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--speed", type=float, default=1.0)
    args = ap.parse_args()
    from tumourmimic.control.identification import nominal_valve_map
    from tumourmimic.rig import load_rig

    with tempfile.TemporaryDirectory() as tmp:
        valves = str(Path(tmp) / "valves.toml")
        nominal_valve_map(load_rig()).save(valves)
        for i in range(args.runs):
            print(json.dumps(one_run(args.trials, args.speed, valves, Path(tmp) / f"run{i}")),
                  flush=True)


if __name__ == "__main__":
    main()
