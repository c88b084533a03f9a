"""Paced real-time benchmark: `tumourmimic run --io` against `tumourmimic twin serve`.

    python3 examples/realtime_bench.py [--runs 5] [--trials 10] [--valves FILE] [--faults]

Per run: a paced box (`twin serve --seed 0`, its own process, port 0) and `tumourmimic
run --io URL --trials N --seed 0 --valves V --json` (default motion, cascaded controller,
heuristic ILC); prints the `realtime` figures, the exit status (and what tripped), and the
3D RMS of every trial against the offline run with the same seed (`tumourmimic run
--trials N --seed 0 --valves V --json`). Targets of the paced figures: deadline misses
<= 0.1 % of the cycles, cycle jitter p99 <= 100 us, mean 3D RMS within 20 % of offline.
`--faults` adds a run with `--loss 0.01` and a run in which the box is killed after the
first trial (the time from the kill to the runner's detection). The machine's load
(`os.getloadavg`) is printed before and after each run: quote it with the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import selectors
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    src = str(ROOT / "src")
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _load() -> str:
    return "/".join(f"{v:.2f}" for v in os.getloadavg())


def _start_box(*args: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "tumourmimic", "twin", "serve", "--host",
                             "127.0.0.1", "--port", "0", "--seed", "0", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env())
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    line = b""
    end = time.monotonic() + 300
    while not line.endswith(b"\n"):
        if time.monotonic() > end or proc.poll() is not None:
            proc.kill()
            raise RuntimeError("twin serve did not start")
        if sel.select(1.0):
            line += os.read(proc.stdout.fileno(), 1)
    return proc, line.decode().split()[-1]


def _stop(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        proc.terminate()
    try:
        _out, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        _out, err = proc.communicate(timeout=20)
    return err.decode()


def _run(*args: str) -> tuple[int, dict]:
    res = subprocess.run([sys.executable, "-m", "tumourmimic", "run", *args],
                         capture_output=True, text=True, env=_env(), timeout=3600)
    try:
        return res.returncode, json.loads(res.stdout)
    except json.JSONDecodeError:
        raise RuntimeError(f"run failed ({res.returncode}): {res.stderr[-2000:]}") from None


def _mean_rms(summary: dict) -> float | None:
    rms = [t["rms_mm"] for t in summary["trials"]]
    return statistics.fmean(rms) if rms else None


def _paced_run(valves: str, trials: int, box_args: tuple[str, ...] = ()) -> dict:
    load0 = _load()
    proc, url = _start_box(*box_args)
    try:
        code, summary = _run("--io", url, "--trials", str(trials), "--seed", "0", "--valves",
                             valves, "--json")
    finally:
        box_log = _stop(proc)
    rt = summary["realtime"]
    det = (summary.get("fault") or {}).get("detected")
    return {"exit": code, "load_before": load0, "load_after": _load(), "realtime": rt,
            "mean_rms_mm": _mean_rms(summary), "trials_done": len(summary["trials"]),
            "tripped": None if det is None else f"{det['name']}: {det['detail']}",
            "box_log": box_log.strip().splitlines()[-3:]}


def _kill_run(valves: str) -> dict:
    """In-process runner; the box is killed after trial 1; kill -> detection time."""
    sys.path.insert(0, str(ROOT / "src"))
    from tumourmimic.control.valve_map import load_valve_map
    from tumourmimic.experiment.runner import RunSettings, run_experiment
    from tumourmimic.motion import make_model
    from tumourmimic.realtime.loop import RemotePlant
    from tumourmimic.rig import load_rig

    nominal = load_rig()
    settings = RunSettings(trials=3, seed=0, ilc="heuristic", valve_map=load_valve_map(valves))
    proc, url = _start_box()
    killed: dict[str, float] = {}

    def progress(stage: str, done: int) -> None:
        if stage == "trial" and done == 1:
            proc.kill()
            killed["t"] = time.perf_counter()

    plant = RemotePlant(url)
    try:
        result = run_experiment(make_model("seppenwoolde"), nominal, settings,
                                progress=progress, plant=plant)
    finally:
        plant.close()
        _stop(proc)
    trip = result.trip or {}
    after = (trip.get("host_monotonic_s", float("nan")) - killed.get("t", float("nan"))) * 1e3
    return {"trials_done": len(result.trials), "trip": trip.get("name"),
            "detail": trip.get("detail"), "kill_to_detection_ms": round(after, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--valves", help="valve map (default: tumourmimic identify --seed 0)")
    ap.add_argument("--faults", action="store_true", help="also the loss and kill runs")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    opts = ap.parse_args()
    valves = opts.valves
    if valves is None:
        valves = str(Path(tempfile.mkdtemp()) / "valves.toml")
        subprocess.run([sys.executable, "-m", "tumourmimic", "identify", "--out", valves,
                        "--seed", "0"], check=True, env=_env(), capture_output=True)
    _code, offline = _run("--trials", str(opts.trials), "--seed", "0", "--valves", valves,
                          "--json")
    off_rms = _mean_rms(offline)
    runs = []
    for i in range(opts.runs):
        r = _paced_run(valves, opts.trials)
        runs.append(r)
        rt = r["realtime"]
        miss = 100.0 * rt["deadline_misses"] / max(1, rt["cycles"])
        ratio = (r["mean_rms_mm"] / off_rms) if r["mean_rms_mm"] and off_rms else float("nan")
        if not opts.json:
            print(f"run {i + 1}: exit {r['exit']}, load {r['load_before']} -> {r['load_after']}, "
                  f"cycles {rt['cycles']}, deadline misses {rt['deadline_misses']} "
                  f"({miss:.3f} %), late {rt['late_frames']}, lost {rt['lost_frames']}, "
                  f"jitter us {rt['cycle_jitter_us']}, round trip us {rt['round_trip_us']}, "
                  f"mean RMS {r['mean_rms_mm']} mm = {ratio:.3f} x offline {off_rms:.4f} mm"
                  + (f"; TRIPPED {r['tripped']}" if r["tripped"] else ""), flush=True)
    out: dict = {"offline_mean_rms_mm": off_rms, "runs": runs}
    if opts.faults:
        out["loss_0.01"] = _paced_run(valves, 2, ("--loss", "0.01"))
        out["kill"] = _kill_run(valves)
        if not opts.json:
            lr = out["loss_0.01"]
            print(f"loss 0.01: exit {lr['exit']}, lost frames {lr['realtime']['lost_frames']} "
                  f"of {lr['realtime']['cycles']} cycles"
                  + (f"; TRIPPED {lr['tripped']}" if lr["tripped"] else ""))
            print(f"kill after trial 1: {out['kill']}")
    ok = [r for r in runs if r["exit"] == 0]
    if ok:
        def med(key: str, sub: str) -> float:
            return statistics.median(r["realtime"][key][sub] for r in ok)
        out["median_of_completed_runs"] = {
            "jitter_us": {s: med("cycle_jitter_us", s) for s in ("p50", "p99", "max")},
            "round_trip_us": {s: med("round_trip_us", s) for s in ("p50", "p99", "max")},
            "deadline_miss_percent": statistics.median(
                100.0 * r["realtime"]["deadline_misses"] / r["realtime"]["cycles"] for r in ok),
            "rms_ratio_to_offline": statistics.median(r["mean_rms_mm"] / off_rms for r in ok),
        }
    if opts.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"completed {len(ok)} of {len(runs)} runs; medians: "
              f"{out.get('median_of_completed_runs')}")


if __name__ == "__main__":
    main()
