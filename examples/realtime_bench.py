"""Paced real-time benchmark: `tumourmimic run --io` against `tumourmimic twin serve`.

    python3 examples/realtime_bench.py [--runs 5] [--trials 10] [--valves FILE] [--faults]

Per run: a paced box (`twin serve --seed 0`, its own process, port 0) and `tumourmimic
run --io URL --trials N --seed 0 --valves V --json` (default motion, cascaded controller,
heuristic ILC); prints the `realtime` figures, the exit status (and what tripped), and the
3D RMS of every trial against the offline run with the same seed (`tumourmimic run
--trials N --seed 0 --valves V --json`). Targets of the paced figures: deadline misses
<= 0.1 % of the cycles, cycle jitter p99 <= 100 us, mean 3D RMS within 20 % of offline.
`--faults` adds a run with `--loss 0.01` and a run in which the box is killed 15 s into
its session, about trial 2 or 3 of 4 (exit status, the one-line report, the finished
trials on disk, and the runner's own detection latency: from its last valid frame to the
trip). The machine's
load (`os.getloadavg`) is printed with each run: quote it with the figures. Last, the
figures over all runs (median, min, max of the jitter percentiles; misses over all
cycles; RMS ratios) and whether each target holds.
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
import threading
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


def _kill_run(valves: str, trials: int = 4, after_s: float = 15.0) -> dict:
    """`run --io URL --out DIR` against a paced box SIGKILLed ``after_s`` into its session.

    The detection latency is the runner's own figure (``fault.detected.after_last_frame_ms``,
    from its last valid sensor frame to the trip); the exit status, the one-line report and
    the files of the finished trials are what a user sees.
    """
    load0 = _load()
    proc, url = _start_box()
    out = Path(tempfile.mkdtemp()) / "results"

    def kill_when_the_session_runs() -> None:
        for raw in iter(proc.stderr.readline, b""):
            if raw.startswith(b"session "):
                time.sleep(after_s)
                proc.kill()
                return

    killer = threading.Thread(target=kill_when_the_session_runs, daemon=True)
    killer.start()
    try:
        res = subprocess.run([sys.executable, "-m", "tumourmimic", "run", "--io", url,
                              "--trials", str(trials), "--seed", "0", "--valves", valves,
                              "--out", str(out)], capture_output=True, text=True, env=_env(),
                             timeout=3600)
    finally:
        proc.kill()
        proc.wait(20)
        killer.join(after_s + 5)
    summary = json.loads((out / "summary.json").read_text())
    det = (summary.get("fault") or {}).get("detected") or {}
    rows = len((out / "metrics.csv").read_text().strip().splitlines()) - 1
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("FAULT DETECTED")]
    return {"exit": res.returncode, "load_before": load0, "load_after": _load(),
            "trip": det.get("name"), "after_last_frame_ms": det.get("after_last_frame_ms"),
            "report_line": lines[0] if len(lines) == 1 else lines,
            "trials_done": len(summary["trials"]), "metrics_rows": rows}


def _range(values: list[float]) -> str:
    return (f"median {statistics.median(values):.1f} (min {min(values):.1f}, max "
            f"{max(values):.1f})")


def _verdict(ok: bool) -> str:
    return "holds" if ok else "DOES NOT HOLD"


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
    say = (lambda *a, **k: None) if opts.json else print
    say(f"offline: {opts.trials} trials, mean 3D RMS {off_rms:.4f} mm", flush=True)
    runs = []
    for i in range(opts.runs):
        r = _paced_run(valves, opts.trials)
        rt = r["realtime"]
        r["miss_percent"] = 100.0 * rt["deadline_misses"] / max(1, rt["cycles"])
        r["rms_ratio"] = (r["mean_rms_mm"] / off_rms) if r["mean_rms_mm"] and off_rms else None
        runs.append(r)
        j, q = rt["cycle_jitter_us"], rt["round_trip_us"]
        ratio = f"{r['rms_ratio']:.3f}" if r["rms_ratio"] is not None else "-"
        say(f"run {i + 1}: exit {r['exit']}, load {r['load_before']} -> {r['load_after']}, "
            f"{r['trials_done']}/{opts.trials} trials, cycles {rt['cycles']}, deadline misses "
            f"{rt['deadline_misses']} ({r['miss_percent']:.3f} %), cycle jitter p50/p99/max "
            f"{j['p50']}/{j['p99']}/{j['max']} us, round trip p50/p99/max "
            f"{q['p50']}/{q['p99']}/{q['max']} us, late {rt['late_frames']}, lost "
            f"{rt['lost_frames']}, mean 3D RMS {r['mean_rms_mm']} mm = {ratio} x offline"
            + (f"; TRIPPED {r['tripped']}" if r["tripped"] else ""), flush=True)
    out: dict = {"offline_mean_rms_mm": off_rms, "runs": runs}
    ok = [r for r in runs if r["exit"] == 0]
    cycles = sum(r["realtime"]["cycles"] for r in runs)
    misses = sum(r["realtime"]["deadline_misses"] for r in runs)
    jit = {s: [r["realtime"]["cycle_jitter_us"][s] for r in runs
               if r["realtime"]["cycle_jitter_us"][s] is not None] for s in ("p50", "p99", "max")}
    ratios = [r["rms_ratio"] for r in ok if r["rms_ratio"] is not None]
    out["over_runs"] = {
        "runs": len(runs), "completed": len(ok), "cycles": cycles, "deadline_misses": misses,
        "deadline_miss_percent": 100.0 * misses / max(1, cycles),
        "cycle_jitter_us": {s: v for s, v in jit.items()},
        "rms_ratio_to_offline": ratios,
        "targets": {
            "deadline_misses_at_most_0.1_percent": 100.0 * misses / max(1, cycles) <= 0.1,
            "jitter_p99_at_most_100_us": bool(jit["p99"]) and max(jit["p99"]) <= 100.0,
            "rms_within_20_percent": len(ratios) == len(runs) and bool(ratios)
            and all(abs(x - 1.0) <= 0.2 for x in ratios),
            "all_runs_completed": len(ok) == len(runs)}}
    o = out["over_runs"]
    say(f"over {len(runs)} runs ({len(ok)} completed all trials), load now {_load()}:")
    for s_ in ("p50", "p99", "max"):
        if jit[s_]:
            say(f"  cycle jitter {s_}: {_range(jit[s_])} us")
    say(f"  deadline misses: {misses} of {cycles} cycles = {o['deadline_miss_percent']:.3f} % "
        f"(target <= 0.1 %: {_verdict(o['targets']['deadline_misses_at_most_0.1_percent'])})")
    say(f"  cycle jitter p99 target <= 100 us in every run: "
        f"{_verdict(o['targets']['jitter_p99_at_most_100_us'])}")
    say(f"  mean 3D RMS / offline per completed run: "
        f"{', '.join(f'{x:.3f}' for x in ratios) or '-'} (target within 20 % in every run: "
        f"{_verdict(o['targets']['rms_within_20_percent'])})")
    if opts.faults:
        lr = out["loss_0.01"] = _paced_run(valves, 2, ("--loss", "0.01"))
        say(f"loss 0.01: exit {lr['exit']}, lost frames {lr['realtime']['lost_frames']} of "
            f"{lr['realtime']['cycles']} cycles, load {lr['load_before']}"
            + (f"; TRIPPED {lr['tripped']}" if lr["tripped"] else ""), flush=True)
        k = out["kill"] = _kill_run(valves)
        say(f"box killed mid-run: exit {k['exit']}, {k['trip']} detected "
            f"{k['after_last_frame_ms']} ms after the last frame (target <= 10 ms), "
            f"{k['trials_done']} finished trial(s) on disk ({k['metrics_rows']} metrics rows), "
            f"load {k['load_before']}; report: {k['report_line']}")
    if opts.json:
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
