"""Error budget: which part of the rig limits the tracking accuracy?

Runs ``tumourmimic run --ilc off --json`` on the default motion for both controllers on
the default rig and on variants of it in which ONE hardware property is idealised
(finer encoders, no Stribeck drop, a faster valve spool, ...), and prints a Markdown table
of the mean 3D and per-axis RMS error over the trials and seeds. The variants are the
shipped rig TOML with one line changed, so twin and controller nominal change together
(the controller is not retuned: the shipped gains are kept, which is what the question
"what does this property cost the shipped controller?" asks).

Usage::

    python3 examples/error_budget.py [--trials 4] [--seeds 0,1]

About 10 s per run on one core; the default settings make 2 x 9 x 2 = 36 runs.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from importlib import resources
from pathlib import Path

#: variant name -> (what it idealises, [(line in the default rig, replacement line)])
VARIANTS: dict[str, tuple[str, list[tuple[str, str]]]] = {
    "default": ("the shipped rig", []),
    "no-stribeck": ("F_S = F_C = 3 N (no Stribeck drop, no stick-slip)",
                    [("static_force_n = 5.0", "static_force_n = 3.0")]),
    "fine-encoder": ("encoders 400000 counts/rev (10x finer)",
                     [("encoder_counts_per_rev = 40000", "encoder_counts_per_rev = 400000")]),
    "fast-spool": ("valve spool 1000 Hz, full stroke 0.3 ms (10x faster)",
                   [("spool_bandwidth_hz = 100.0", "spool_bandwidth_hz = 1000.0"),
                    ("spool_full_stroke_ms = 3.0", "spool_full_stroke_ms = 0.3")]),
    "no-slew-limit": ("valve spool without its slew limit (full stroke 0.03 ms)",
                      [("spool_full_stroke_ms = 3.0", "spool_full_stroke_ms = 0.03")]),
    "lag-spool": ("the older ideal spool: first-order lag 3 ms, no slew limit",
                  [('spool_model = "second-order"', 'spool_model = "first-order"')]),
    "fine-encoder+fast-spool": ("finer encoder and faster spool together",
                                [("encoder_counts_per_rev = 40000",
                                  "encoder_counts_per_rev = 400000"),
                                 ("spool_bandwidth_hz = 100.0", "spool_bandwidth_hz = 1000.0"),
                                 ("spool_full_stroke_ms = 3.0", "spool_full_stroke_ms = 0.3")]),
    "no-sensor-noise": ("position and pressure noise off (quantisation kept)",
                        [("position_noise_um = 2.0", "position_noise_um = 0.0"),
                         ("pressure_noise_kpa = 0.2", "pressure_noise_kpa = 0.0")]),
    "big-valve": ("valve conductance 3x (3e-9 m^3/(s Pa))",
                  [("sonic_conductance_max_m3_s_pa = 1.0e-9",
                    "sonic_conductance_max_m3_s_pa = 3.0e-9")]),
}


def variant_rig(text: str, changes: list[tuple[str, str]]) -> str:
    """The default rig text with each ``old`` line replaced; each must occur exactly once."""
    for old, new in changes:
        n = sum(1 for line in text.splitlines() if line.split("#")[0].strip() == old)
        if n != 1:
            raise SystemExit(f"error_budget: the default rig has {n} lines '{old}', "
                             "expected exactly one (has the rig file changed?)")
        text = "\n".join(new if line.split("#")[0].strip() == old else line
                         for line in text.splitlines()) + "\n"
    return text


def run_once(rig: Path, controller: str, trials: int, seed: int) -> dict[str, float]:
    """Mean RMS (3D and per axis, mm) and worst max over the trials of one run."""
    cmd = [sys.executable, "-m", "tumourmimic", "run", "--rig", str(rig),
           "--controller", controller, "--ilc", "off", "--trials", str(trials),
           "--seed", str(seed), "--json"]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"error_budget: {' '.join(cmd)} failed:\n{out.stderr}")
    summary = json.loads(out.stdout)
    trials_ = summary["trials"]
    res = {"3D": statistics.fmean(t["rms_mm"] for t in trials_),
           "max": max(t["max_mm"] for t in trials_),
           "hf": summary["valve_activity_last_trial"]["hf_rms"]}
    for axis in ("LR", "AP", "CC"):
        res[axis] = statistics.fmean(t["rms_axis_mm"][axis] for t in trials_)
    return res


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--seeds", default="0,1", help="comma-separated seeds")
    parser.add_argument("--variants", default=",".join(VARIANTS),
                        help="comma-separated subset of: " + ", ".join(VARIANTS))
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    names = args.variants.split(",")
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        raise SystemExit(f"error_budget: unknown variant(s) {unknown}; "
                         f"allowed: {', '.join(VARIANTS)}")
    default_text = (resources.files("tumourmimic") / "data" / "default_rig.toml").read_text()
    print(f"mean over {args.trials} trials x seeds {seeds}; ILC off; mm")
    print("| variant | what is idealised | controller | 3D RMS | LR | AP | CC | worst max "
          "| command RMS > 20 Hz |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            what, changes = VARIANTS[name]
            rig = Path(tmp) / f"{name}.toml"
            rig.write_text(variant_rig(default_text, changes))
            for controller in ("cascaded", "pid"):
                runs = [run_once(rig, controller, args.trials, s) for s in seeds]
                m = {k: statistics.fmean(r[k] for r in runs) for k in ("3D", "LR", "AP", "CC")}
                worst = max(r["max"] for r in runs)
                hf = max(r["hf"] for r in runs)
                print(f"| {name} | {what} | {controller} | {m['3D']:.4f} | {m['LR']:.4f} "
                      f"| {m['AP']:.4f} | {m['CC']:.4f} | {worst:.3f} | {hf:.3f} |",
                      flush=True)


if __name__ == "__main__":
    main()
