"""Which true parameter makes the controller given the true rig worse than the nominal one?

For one twin (``--seed S`` at ``--mismatch-scale 2``), the cascaded controller runs the
default motion (4 trials, ILC off) with ``--nominal-rig`` a hybrid rig: the nominal rig
with one group of parameters taken from the twin's true rig. The error is the end
effector's, from the twin's TRUE state. Groups:

- ``default``: the nominal rig itself; ``all``: the true rig;
- ``mass`` (reduced masses and payload), ``m1``/``m2``/``m3`` (one cylinder's reduced mass);
- ``friction`` (every LuGre parameter), ``valves``, ``dead`` (dead volumes);
- ``nomass``: the true rig with the nominal reduced masses (what ``rig_controller.toml`` does).

Usage::

    PYTHONPATH=src python3 examples/controller_mass_effect.py --seed 101 \\
        --groups default,all,mass,m1,m2,m3,friction,valves,dead,nomass

Prints one line per group: mean RMS over the trials (mm), each trial, wall time and load.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import tomli_w

from tumourmimic.commission.rig_toml import rig_document
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch
from tumourmimic.rig.params import RigParams, read_rig_file

FRICTION = ("lugre_sigma0_n_m", "lugre_sigma1_n_s_m", "lugre_sigma2_n_s_m", "coulomb_force_n",
            "static_force_n", "stribeck_velocity_m_s")


def hybrid(nominal: RigParams, true: RigParams, group: str) -> RigParams:
    """The nominal rig with the parameters of ``group`` from the true rig."""
    if group == "all":
        return true
    if group == "nomass":
        return replace(true, cylinders=tuple(
            replace(t, reduced_mass_kg=n.reduced_mass_kg)
            for t, n in zip(true.cylinders, nominal.cylinders, strict=True)))
    cyl = []
    for j, (cn, ct) in enumerate(zip(nominal.cylinders, true.cylinders, strict=True)):
        c = cn
        if group == "mass" or group == f"m{j + 1}":
            c = replace(c, reduced_mass_kg=ct.reduced_mass_kg)
        if group == "friction":
            c = replace(c, **{k: getattr(ct, k) for k in FRICTION})
        if group == "dead":
            c = replace(c, dead_volume_a_m3=ct.dead_volume_a_m3,
                        dead_volume_b_m3=ct.dead_volume_b_m3)
        cyl.append(c)
    rig = replace(nominal, cylinders=tuple(cyl))
    if group == "valves":
        rig = replace(rig, valves=true.valves)
    if group == "mass":
        rig = replace(rig, load=true.load)
    return rig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--scale", type=float, default=2.0)
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--groups", default="default,all,mass,nomass")
    args = ap.parse_args()
    nominal = read_rig_file()
    true = apply_mismatch(nominal, ParameterMismatch().scaled(args.scale), args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        for group in args.groups.split(","):
            extra: list[str] = []
            if group != "default":
                path = Path(tmp) / f"rig_{group}.toml"
                path.write_text(tomli_w.dumps(rig_document(hybrid(nominal, true, group))))
                extra = ["--nominal-rig", str(path)]
            t0 = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "tumourmimic", "run", "--ilc", "off",
                                "--trials", str(args.trials), "--seed", str(args.seed),
                                "--mismatch-scale", str(args.scale), "--json", *extra],
                               capture_output=True, text=True, check=False)
            if r.returncode not in (0, 3):
                print(args.seed, group, "failed:", r.stderr.strip()[-300:], flush=True)
                continue
            rms = [t["rms_mm"] for t in json.loads(r.stdout)["trials"]]
            print(f"{args.seed} {group}: {sum(rms) / len(rms):.4f} mm "
                  f"({', '.join(f'{v:.4f}' for v in rms)}), {time.perf_counter() - t0:.0f} s, "
                  f"load {os.getloadavg()[0]:.1f}", flush=True)


if __name__ == "__main__":
    main()
