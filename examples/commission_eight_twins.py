"""Commission and calibrate eight twins with hidden parameters; does the calibration help?

For every seed (default 100-107) at ``--mismatch-scale 2``:

1. ``tumourmimic commission --seed S --mismatch-scale 2 --out DIR`` (the twin's true rig is
   the one ``run --seed S --mismatch-scale 2`` drives);
2. ``tumourmimic calibrate DIR --out DIR/rig.toml --json``: the fitted parameters, their
   errors against the evaluation-only ``truth.toml`` and ``within_tolerance``;
3. four runs of the cascaded controller on the default motion, 4 trials, ILC off, on that
   same twin: with the default nominal rig, with ``--nominal-rig DIR/rig_controller.toml``
   (the calibrated rig with the nominal masses the controller was tuned with, as
   ``calibrate`` writes it for the controller), with ``--nominal-rig`` the true rig (the
   controller given the true parameters) and with the true rig under the same rule (true
   parameters, nominal masses); and a fifth with ``--nominal-rig DIR/rig.toml`` (the
   calibrated rig with its fitted masses). The error is the end effector's, from the
   twin's TRUE state.

Prints two Markdown tables (fit errors per twin, RMS per twin) and writes them with the raw
JSON to ``--out``. Usage::

    PYTHONPATH=src python3 examples/commission_eight_twins.py --out /tmp/eight [--seeds 100-107]
        [--baseline-only] [--tables-only] [--figure docs/commission_eight.png]

One twin at a time, one process at a time (the figures are wall times: the load average
of ``uptime`` is written next to each). ``--baseline-only`` does only the runs that do not
depend on commissioning (default nominal rig, true parameters); a later full call reuses
them, and reuses a commissioning folder that is already complete. Delete ``--out`` to
start afresh.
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
from pathlib import Path

#: Groups of the acceptance table: (label, parameter-name suffix, tolerance, unit)
GROUPS = (("mass", "reduced_mass_kg", 0.10, "%"),
          ("F_C", "coulomb_force_n", 0.15, "%"),
          ("F_S", "static_force_n", 0.15, "%"),
          ("C (valves)", "sonic_conductance_max_m3_s_pa", 0.05, "%"),
          ("V_0", "_m3", 0.20, "%"),
          ("offsets", "zero_offset_m", 20e-6, "um"))


def _load() -> float:
    """1-minute load average (``uptime``'s first figure)."""
    return os.getloadavg()[0]


def _true_rig_file(d: Path, seed: int, scale: float) -> Path:
    """The seed's true rig as a loadable rig file (what ``run --seed S --mismatch-scale K``
    drives), without the evaluation-only table; next to the commissioning folder ``d``
    (which ``commission`` must create itself)."""
    import tomli_w

    path = d.with_name(d.name + "_true_rig.toml")
    if (d / "truth.toml").is_file():
        doc = tomllib.loads((d / "truth.toml").read_text())
        doc.pop("evaluation_only", None)
    else:
        from tumourmimic.commission.rig_toml import rig_document
        from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch
        from tumourmimic.rig.params import read_rig_file

        doc = rig_document(apply_mismatch(read_rig_file(), ParameterMismatch().scaled(scale),
                                          seed))
    path.write_text(tomli_w.dumps(doc))
    return path


def _nominal_masses(path: Path) -> Path:
    """The rig file ``path`` with the nominal rig's reduced masses (the controller's rule)."""
    import tomli_w

    from tumourmimic.rig.params import read_rig_file

    doc = tomllib.loads(path.read_text())
    doc["cylinders"]["reduced_mass_kg"] = [c.reduced_mass_kg for c in read_rig_file().cylinders]
    out = path.with_name(path.stem + "_nominal_masses.toml")
    out.write_text(tomli_w.dumps(doc))
    return out


def _run(seed: int, scale: float, trials: int, extra: list[str]) -> dict:
    t0, load0 = time.perf_counter(), _load()
    r = _cli("run", "--ilc", "off", "--trials", str(trials), "--seed", str(seed),
             "--mismatch-scale", str(scale), "--json", *extra)
    if r.returncode not in (0, 3):
        return {"error": r.stderr.strip()[-300:]}
    summary = json.loads(r.stdout)
    rms = [t["rms_mm"] for t in summary["trials"]]
    return {"rms_mm_mean": statistics.fmean(rms), "rms_mm_last": rms[-1],
            "rms_mm": rms, "fault": summary.get("fault") is not None,
            "wall_s": time.perf_counter() - t0, "load": (load0 + _load()) / 2}


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    return subprocess.run([sys.executable, "-m", "tumourmimic", *args], capture_output=True,
                          text=True, env=env, check=False)


def one_twin(seed: int, out: Path, scale: float, trials: int,
             previous: dict | None = None, baseline_only: bool = False) -> dict:
    """Commission (unless a complete folder is there), calibrate, run. The runs with the
    default nominal rig and with the true parameters are reused from ``previous``; the
    calibrated run is reused only when the rig file is unchanged."""
    d = out / f"seed_{seed}"
    prev = previous or {}
    res: dict = {"seed": seed, "runs": {}}
    for key in ("commission_s", "commission_load", "calibrate_s", "calibrate_load",
                "calibration"):  # not "error": a failed step is tried again
        if key in prev:
            res[key] = prev[key]
    true_rig = _true_rig_file(d, seed, scale)
    for name, extra in (("default", []), ("true", ["--nominal-rig", str(true_rig)]),
                        ("true_nominal_masses",
                         ["--nominal-rig", str(_nominal_masses(true_rig))])):
        kept = prev.get("runs", {}).get(name)
        res["runs"][name] = kept if kept and "error" not in kept else _run(seed, scale,
                                                                           trials, extra)
    if baseline_only:
        return res
    report = d / "report.json"
    done = report.is_file() and json.loads(report.read_text()).get("status") == "complete"
    if not done:
        t0, load0 = time.perf_counter(), _load()
        r = _cli("commission", "--seed", str(seed), "--mismatch-scale", str(scale),
                 "--out", str(d), "--json")
        res["commission_s"] = time.perf_counter() - t0
        res["commission_load"] = (load0 + _load()) / 2
        if r.returncode != 0:
            res["error"] = r.stderr.strip()[-400:]
            return res
    ctrl = d / "rig_controller.toml"
    old_rig = ctrl.read_text() if ctrl.is_file() else None
    old_full = (d / "rig.toml").read_text() if (d / "rig.toml").is_file() else None
    t0, load0 = time.perf_counter(), _load()
    r = _cli("calibrate", str(d), "--out", str(d / "rig.toml"), "--json")
    if r.returncode != 0:
        res["error"] = r.stderr.strip()[-400:]
        return res
    res["calibration"] = json.loads(r.stdout)
    res["calibrate_s"] = time.perf_counter() - t0
    res["calibrate_load"] = (load0 + _load()) / 2
    kept = prev.get("runs", {}).get("calibrated")
    same_rig = old_rig is not None and old_rig == ctrl.read_text()
    res["runs"]["calibrated"] = (kept if kept and "error" not in kept and same_rig else
                                 _run(seed, scale, trials, ["--nominal-rig", str(ctrl)]))
    # the calibrated rig with its fitted masses (rig.toml): the controller's tuning is
    # multiplied by them (see controller_mass_effect.py); kept for comparison
    full = d / "rig.toml"
    kept = prev.get("runs", {}).get("calibrated_all_masses")
    same_full = old_full is not None and old_full == full.read_text()
    res["runs"]["calibrated_all_masses"] = (
        kept if kept and "error" not in kept and same_full else
        _run(seed, scale, trials, ["--nominal-rig", str(full)]))
    return res


def _worst(errors: dict[str, float], suffix: str) -> float:
    vals = [abs(v) for k, v in errors.items() if k.endswith(suffix) and v is not None]
    return max(vals) if vals else float("nan")


def _missing(cal: dict, suffix: str) -> list[str]:
    """Toleranced parameters of the group that the calibration could not fit."""
    return [k.split(".")[0] for k in cal["within_tolerance_each"]
            if k.endswith(suffix) and cal["errors_vs_truth"].get(k) is None]


def _fmt_time(res: dict, key: str) -> str:
    if key + "_s" not in res:
        return "-"
    return f"{res[key + '_s']:.0f} s (load {res.get(key + '_load', float('nan')):.1f})"


def tables(results: list[dict]) -> str:
    head = "| seed | " + " | ".join(f"{g[0]} (tol {g[2] * 1e6:.0f} um)" if g[3] == "um" else
                                   f"{g[0]} (tol {g[2] * 100:.0f} %)" for g in GROUPS)
    lines = ["Largest |error| per group against the hidden truth (% or um):", "",
             head + " | within tolerance | commissioning | calibration |",
             "|" + "---|" * (len(GROUPS) + 4)]
    for res in results:
        if "calibration" not in res:
            lines.append(f"| {res['seed']} | {res.get('error', 'not calibrated')} |")
            continue
        e = res["calibration"]["errors_vs_truth"]
        cells = []
        for _, suffix, _, unit in GROUPS:
            w = _worst(e, suffix)
            txt = f"{w * 1e6:.1f}" if unit == "um" else f"{w * 100:.1f}"
            missing = _missing(res["calibration"], suffix)
            cells.append(txt + (f" (not fitted: {', '.join(missing)})" if missing else ""))
        ok = "yes" if res["calibration"]["within_tolerance"] else "NO"
        lines.append(f"| {res['seed']} | " + " | ".join(cells) + f" | {ok} | "
                     f"{_fmt_time(res, 'commission')} | {_fmt_time(res, 'calibrate')} |")
    lines += ["", "Every parameter with a tolerance, signed error (% ; offsets in um):", ""]
    names = sorted({k for r in results if "calibration" in r
                    for k in r["calibration"]["within_tolerance_each"]})
    seeds = [r for r in results if "calibration" in r]
    lines.append("| parameter | " + " | ".join(str(r["seed"]) for r in seeds) + " |")
    lines.append("|" + "---|" * (len(seeds) + 1))
    for n in names:
        cells = []
        for r in seeds:
            v = r["calibration"]["errors_vs_truth"].get(n)
            ok = r["calibration"]["within_tolerance_each"].get(n, False)
            txt = "-" if v is None else (f"{v * 1e6:+.1f}" if n.endswith("offset_m")
                                         else f"{v * 100:+.1f}")
            cells.append(txt if ok else f"**{txt}**")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    lines += ["", "Cascaded controller, default motion, 4 trials, ILC off, mean 3D RMS over "
              "the trials (mm, twin's true state):", "",
              "| seed | default nominal | calibrated (rig_controller.toml) | true parameters "
              "| true, nominal masses | calibrated <= default | calibrated within 10 % of "
              "true | ... of true, nominal masses | calibrated with the fitted masses "
              "(rig.toml) |",
              "|---|---|---|---|---|---|---|---|---|"]
    for res in results:
        r = res["runs"]
        try:
            d, t = r["default"]["rms_mm_mean"], r["true"]["rms_mm_mean"]
        except KeyError:
            lines.append(f"| {res['seed']} | {r} |")
            continue
        tn = r.get("true_nominal_masses", {}).get("rms_mm_mean", float("nan"))
        c = r.get("calibrated", {}).get("rms_mm_mean")
        if c is None:
            lines.append(f"| {res['seed']} | {d:.4f} | - | {t:.4f} | {tn:.4f} | - | - | - "
                         "| - |")
            continue
        ca = r.get("calibrated_all_masses", {}).get("rms_mm_mean", float("nan"))
        lines.append(f"| {res['seed']} | {d:.4f} | {c:.4f} | {t:.4f} | {tn:.4f} | "
                     f"{'yes' if c <= d else 'NO'} | {'yes' if c <= 1.1 * t else 'NO'} | "
                     f"{'yes' if c <= 1.1 * tn else 'NO'} | {ca:.4f} |")
    return "\n".join(lines)


def figure(results: list[dict], path: Path) -> None:
    """Three panels: |error| / tolerance per parameter group and twin, the three RMS per
    twin, and the wall times of commissioning and calibration with the load."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 3, figsize=(16, 4.4))
    cal = [r for r in results if "calibration" in r]
    ax = axes[0]
    width = 0.8 / len(GROUPS)
    for j, (label, suffix, tol, _) in enumerate(GROUPS):
        vals = [_worst(r["calibration"]["errors_vs_truth"], suffix) / tol for r in cal]
        for n, r in enumerate(cal):
            if _missing(r["calibration"], suffix):
                ax.text(n + (j - len(GROUPS) / 2 + 0.5) * width, 0.02, "not fitted",
                        rotation=90, fontsize=6, ha="center", va="bottom")
        ax.bar(np.arange(len(cal)) + (j - len(GROUPS) / 2 + 0.5) * width, vals, width,
               label=label)
    ax.axhline(1.0, color="k", lw=1, ls="--")
    ax.set_xticks(np.arange(len(cal)), [str(r["seed"]) for r in cal])
    ax.set(title="largest |error| / tolerance (<= 1 passes)", xlabel="twin (seed)")
    ax.legend(fontsize=7, ncol=2)
    ax = axes[1]
    names = {"default": "default nominal rig", "calibrated": "calibrated (nominal masses)",
             "true": "true parameters", "true_nominal_masses": "true, nominal masses"}
    for j, (n, label) in enumerate(names.items()):
        vals = [r["runs"].get(n, {}).get("rms_mm_mean", np.nan) * 1e3 for r in results]
        ax.bar(np.arange(len(results)) + (j - 1.5) * 0.2, vals, 0.2, label=label)
    ax.set_xticks(np.arange(len(results)), [str(r["seed"]) for r in results])
    ax.set(title="cascaded, default motion, 4 trials, ILC off", xlabel="twin (seed)",
           ylabel="mean 3D RMS, um (true state)")
    ax.legend(fontsize=7)
    ax = axes[2]
    for j, (key, label) in enumerate((("commission", "commissioning"),
                                      ("calibrate", "calibration"))):
        vals = [r.get(key + "_s", np.nan) / 60 for r in results]
        bars = ax.bar(np.arange(len(results)) + (j - 0.5) * 0.4, vals, 0.4, label=label)
        for b, r in zip(bars, results, strict=True):
            if key + "_load" in r:
                ax.text(b.get_x() + b.get_width() / 2, b.get_height(),
                        f"{r[key + '_load']:.0f}", ha="center", va="bottom", fontsize=6)
    ax.set_xticks(np.arange(len(results)), [str(r["seed"]) for r in results])
    ax.set(title="wall time (label: load average during it)", xlabel="twin (seed)",
           ylabel="min")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--seeds", default="100-107", help="LO-HI, or a list in the order to do")
    ap.add_argument("--scale", type=float, default=2.0)
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--baseline-only", action="store_true")
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument("--tables-only", action="store_true",
                    help="run nothing: tables and figure from --out/results.json")
    args = ap.parse_args()
    if "," in args.seeds:  # an order of its own: "106,103,100"
        seeds = [int(v) for v in args.seeds.split(",")]
    else:
        lo, _, hi = args.seeds.partition("-")
        seeds = list(range(int(lo), int(hi or lo) + 1))
    args.out.mkdir(parents=True, exist_ok=True)
    store = args.out / "results.json"
    previous: dict[int, dict] = {}
    if store.is_file():
        previous = {r["seed"]: r for r in json.loads(store.read_text())}
    for seed in [] if args.tables_only else seeds:
        res = one_twin(seed, args.out, args.scale, args.trials, previous.get(seed),
                       args.baseline_only)
        previous[seed] = res
        # after every twin: a crash or a deadline loses at most one twin's work
        store.write_text(json.dumps([previous[k] for k in sorted(previous)], indent=2))
        print(f"seed {seed} done (load {_load():.1f})", flush=True)
    results = [previous[k] for k in sorted(previous) if k in seeds]
    text = tables(results)
    (args.out / "table.md").write_text(text + "\n")
    if args.figure is not None:
        figure(results, args.figure)
    print(text)


if __name__ == "__main__":
    main()
