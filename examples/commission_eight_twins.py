"""Commission and calibrate eight twins with hidden parameters; does the calibration help?

For every seed (default 100-107) at ``--mismatch-scale 2``:

1. ``tumourmimic commission --seed S --mismatch-scale 2 --out DIR`` (the twin's true rig is
   the one ``run --seed S --mismatch-scale 2`` drives);
2. ``tumourmimic calibrate DIR --out DIR/rig.toml --json``: the fitted parameters, their
   errors against the evaluation-only ``truth.toml`` and ``within_tolerance``;
3. three runs of the cascaded controller on the default motion, 4 trials, ILC off, on that
   same twin: with the default nominal rig, with ``--nominal-rig DIR/rig.toml`` (the
   calibrated one) and with ``--nominal-rig`` the true rig (the controller given the true
   parameters). The error is the end effector's, from the twin's TRUE state.

Prints two Markdown tables (fit errors per twin, RMS per twin) and writes them with the raw
JSON to ``--out``. Usage::

    python3 examples/commission_eight_twins.py --out /tmp/eight [--seeds 100-107] [--workers 2]

Wall time: about 2 min of commissioning, 20 s of calibration and 3 runs of about 15 s per
twin on one core of a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

#: Groups of the acceptance table: (label, parameter-name suffix, tolerance, unit)
GROUPS = (("mass", "reduced_mass_kg", 0.10, "%"),
          ("F_C", "coulomb_force_n", 0.15, "%"),
          ("F_S", "static_force_n", 0.15, "%"),
          ("C (valves)", "sonic_conductance_max_m3_s_pa", 0.05, "%"),
          ("V_0", "_m3", 0.20, "%"),
          ("offsets", "zero_offset_m", 20e-6, "um"))


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    return subprocess.run([sys.executable, "-m", "tumourmimic", *args], capture_output=True,
                          text=True, env=env, check=False)


def one_twin(seed: int, out: Path, scale: float, trials: int,
             previous: dict | None = None) -> dict:
    """Commission (unless done), calibrate, run; runs of an earlier call are reused when
    what they depend on is unchanged (the twin, and for 'calibrated' the rig file)."""
    d = out / f"seed_{seed}"
    old_rig = (d / "rig.toml").read_text() if (d / "rig.toml").is_file() else None
    t0 = time.perf_counter()
    if not (d / "commission.h5").is_file():
        r = _cli("commission", "--seed", str(seed), "--mismatch-scale", str(scale),
                 "--out", str(d), "--json")
        if r.returncode != 0:
            return {"seed": seed, "error": r.stderr.strip()[-400:]}
    t_comm = time.perf_counter() - t0
    t0 = time.perf_counter()
    r = _cli("calibrate", str(d), "--out", str(d / "rig.toml"), "--json")
    if r.returncode != 0:
        return {"seed": seed, "error": r.stderr.strip()[-400:]}
    cal = json.loads(r.stdout)
    t_cal = time.perf_counter() - t0
    # The true rig as a loadable rig file (truth.toml without its evaluation-only table).
    import tomli_w

    doc = tomllib.loads((d / "truth.toml").read_text())
    doc.pop("evaluation_only", None)
    (d / "true_rig.toml").write_text(tomli_w.dumps(doc))
    runs = {}
    same_rig = old_rig is not None and old_rig == (d / "rig.toml").read_text()
    for name, extra in (("default", []), ("calibrated", ["--nominal-rig", str(d / "rig.toml")]),
                        ("true", ["--nominal-rig", str(d / "true_rig.toml")])):
        kept = (previous or {}).get("runs", {}).get(name)
        if kept and "error" not in kept and (name != "calibrated" or same_rig):
            runs[name] = kept
            continue
        r = _cli("run", "--ilc", "off", "--trials", str(trials), "--seed", str(seed),
                 "--mismatch-scale", str(scale), "--json", *extra)
        if r.returncode not in (0, 3):
            runs[name] = {"error": r.stderr.strip()[-300:]}
            continue
        summary = json.loads(r.stdout)
        rms = [t["rms_mm"] for t in summary["trials"]]
        runs[name] = {"rms_mm_mean": statistics.fmean(rms), "rms_mm_last": rms[-1],
                      "fault": summary.get("fault") is not None}
    return {"seed": seed, "calibration": cal, "runs": runs, "commission_s": t_comm,
            "calibrate_s": t_cal}


def _worst(errors: dict[str, float], suffix: str) -> float:
    vals = [abs(v) for k, v in errors.items() if k.endswith(suffix) and v is not None]
    return max(vals) if vals else float("nan")


def tables(results: list[dict]) -> str:
    head = "| seed | " + " | ".join(f"{g[0]} (tol {g[2] * 1e6:.0f} um)" if g[3] == "um" else
                                   f"{g[0]} (tol {g[2] * 100:.0f} %)" for g in GROUPS)
    lines = ["Largest |error| per group against the hidden truth:", "",
             head + " | within tolerance | commission s | calibrate s |",
             "|" + "---|" * (len(GROUPS) + 4)]
    for res in results:
        if "error" in res:
            lines.append(f"| {res['seed']} | {res['error']} |")
            continue
        e = res["calibration"]["errors_vs_truth"]
        cells = []
        for _, suffix, _, unit in GROUPS:
            w = _worst(e, suffix)
            cells.append(f"{w * 1e6:.1f}" if unit == "um" else f"{w * 100:.1f}")
        ok = "yes" if res["calibration"]["within_tolerance"] else "NO"
        lines.append(f"| {res['seed']} | " + " | ".join(cells)
                     + f" | {ok} | {res['commission_s']:.0f} | {res['calibrate_s']:.0f} |")
    lines += ["", "Cascaded controller, default motion, 4 trials, ILC off, mean 3D RMS over "
              "the trials (mm, twin's true state):", "",
              "| seed | default nominal | calibrated nominal | true parameters | "
              "calibrated <= default | calibrated within 10 % of true |",
              "|---|---|---|---|---|---|"]
    for res in results:
        if "error" in res:
            continue
        r = res["runs"]
        try:
            d, c, t = (r[k]["rms_mm_mean"] for k in ("default", "calibrated", "true"))
        except KeyError:
            lines.append(f"| {res['seed']} | {r} |")
            continue
        lines.append(f"| {res['seed']} | {d:.4f} | {c:.4f} | {t:.4f} | "
                     f"{'yes' if c <= d else 'NO'} | {'yes' if c <= 1.1 * t else 'NO'} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--seeds", default="100-107")
    ap.add_argument("--scale", type=float, default=2.0)
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    lo, _, hi = args.seeds.partition("-")
    seeds = list(range(int(lo), int(hi or lo) + 1))
    args.out.mkdir(parents=True, exist_ok=True)
    previous: dict[int, dict] = {}
    if (args.out / "results.json").is_file():
        previous = {r["seed"]: r for r in json.loads((args.out / "results.json").read_text())}
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(one_twin, seeds, [args.out] * len(seeds),
                                [args.scale] * len(seeds), [args.trials] * len(seeds),
                                [previous.get(sd) for sd in seeds]))
    (args.out / "results.json").write_text(json.dumps(results, indent=2))
    text = tables(results)
    (args.out / "table.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
