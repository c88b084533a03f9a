"""The file loop against the in-process run: plan, then (twin play, learn) per trial.

What a rig with a real-time target does, with the twin standing in for the rig::

    tumourmimic plan --motion TRACE --start S --duration D --out PLAN
    tumourmimic twin play PLAN PLAN/desired_001.mat --out rec_001.mat   # the target's trial
    tumourmimic learn PLAN rec_001.mat                                 # -> desired_002
    ... five times

and, for comparison, ``tumourmimic run --motion TRACE --start S --duration D --trials 5``
(replay mode, the learner inside the loop). Prints per trial the true 3D end-effector RMS
and maximum error of both and their ratio, as a Markdown table, and the commands used.

Usage::

    python3 examples/file_loop.py TRACE.csv \
        [--start 100] [--duration 60] [--trials 5] [--format mat] [--work DIR]

The twin identifies its valves before every play (as ``run`` does before its run), so a
play takes the identification plus the simulated trial.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path


def _cli(*args: str) -> dict:
    cmd = [sys.executable, "-m", "tumourmimic", *args, "--json"]
    print("$ tumourmimic " + " ".join(args), file=sys.stderr, flush=True)
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"failed ({out.returncode}): {' '.join(cmd)}\n{out.stderr}")
    return json.loads(out.stdout)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trace")
    ap.add_argument("--start", default="100")
    ap.add_argument("--duration", default="60")
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--format", default="mat")
    ap.add_argument("--seed", default="0")
    ap.add_argument("--work", default=None, help="keep the plan and recordings here")
    a = ap.parse_args()
    work = Path(a.work) if a.work else Path(tempfile.mkdtemp(prefix="file_loop_"))
    work.mkdir(parents=True, exist_ok=True)
    plan = work / "plan"
    motion = ["--motion", a.trace, "--start", a.start, "--duration", a.duration]
    _cli("plan", *motion, "--format", a.format, "--out", str(plan), "--force")
    suffix = ".csv" if a.format == "csv" else ".h5" if a.format == "h5" else ".mat"
    files = []
    desired = plan / f"desired_001{suffix}"
    for j in range(1, a.trials + 1):
        rec = work / f"rec_{j:03d}{suffix}"
        _cli("twin", "play", str(plan), str(desired), "--out", str(rec), "--seed", a.seed)
        step = _cli("learn", str(plan), str(rec))
        files.append(step)
        desired = Path(step["next_desired"])
    run = _cli("run", *motion, "--trials", str(a.trials), "--seed", a.seed)
    print("| trial | file loop RMS / max, mm | in-process RMS / max, mm | RMS ratio |")
    print("|---:|---:|---:|---:|")
    for step, tr in zip(files, run["trials"], strict=True):
        f_rms, f_max = step["true"]["rms_mm"], step["true"]["max_mm"]
        print(f"| {step['trial']} | {f_rms:.4f} / {f_max:.4f} | {tr['rms_mm']:.4f} / "
              f"{tr['max_mm']:.4f} | {f_rms / tr['rms_mm']:.3f} |")
    print(f"\nplan and recordings in {work}")


if __name__ == "__main__":
    main()
