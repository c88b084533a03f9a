"""``tumourmimic identify``: valve identification on the digital twin, written as TOML.

Listed in :data:`tumourmimic.cli.commands.ALL`.
"""

from __future__ import annotations

import time

import click

from tumourmimic.cli.options import (
    json_option,
    no_mismatch_option,
    no_noise_option,
    rig_option,
    seed_option,
)
from tumourmimic.io import strict_json


@click.command()
@click.option("--out", "out_path", metavar="FILE.toml", required=True,
              help="Where to write the identified valve map.")
@rig_option()
@seed_option("Seed of the parameter mismatch and the sensor noise (the same seed as "
             "'tumourmimic run --seed').")
@no_noise_option()
@no_mismatch_option()
@json_option()
def identify(out_path: str, rig_path: str | None, seed: int, no_noise: bool,
             no_mismatch: bool, as_json: bool) -> None:
    """Identify the six valve maps m' = f(u, p) on the twin (blocked pistons).

    Every valve is swept over a grid of inputs with the pistons held; the mass flow follows
    from the pressure rate (m' = V p' / (n R T), nominal volumes) and is fitted by the ISO
    6358 structure, monotone in u. The file is what 'tumourmimic run --valves FILE' loads.
    """
    from tumourmimic.cli.motion_options import output_path
    from tumourmimic.experiment.closed_loop import identify_on_twin
    from tumourmimic.rig import load_rig
    from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch
    from tumourmimic.rig.params import VALVE_NAMES

    path = output_path(out_path, "--out", (".toml",))
    seed_n = seed
    nominal = load_rig(rig_path)
    mismatch = ParameterMismatch.none() if no_mismatch else ParameterMismatch()
    true_rig = apply_mismatch(nominal, mismatch, seed_n)
    t0 = time.perf_counter()
    result = identify_on_twin(true_rig, nominal, seed=seed_n, sensor_noise=not no_noise)
    wall = time.perf_counter() - t0
    result.valve_map.save(path)
    summary = {
        "out": str(path),
        "seed": seed_n,
        "sweeps": len(result.sweeps),
        "simulated_s": round(result.simulated_s, 3),
        "wall_s": round(wall, 2),
        "valves": {
            name: {
                "critical_pressure_ratio": round(float(result.b[k]), 3),
                "conductance_full_m3_s_pa": float(f"{result.c_fill[k, -1]:.4e}"),
                "residual_rms_kg_s": float(f"{result.residual_rms_kg_s[k]:.3e}"),
            }
            for k, name in enumerate(VALVE_NAMES)
        },
    }
    if as_json:
        click.echo(strict_json.dumps(summary))
        return
    click.echo(f"valve map written to {path} ({summary['sweeps']} sweeps, "
               f"{summary['simulated_s']:.1f} s simulated, {wall:.1f} s)")
    click.echo("valve  b      C(u=1) m^3/(s Pa)  fit residual kg/s")
    for name, v in summary["valves"].items():
        click.echo(f"{name:5s}  {v['critical_pressure_ratio']:.3f}  "
                   f"{v['conductance_full_m3_s_pa']:.3e}          "
                   f"{v['residual_rms_kg_s']:.2e}")


