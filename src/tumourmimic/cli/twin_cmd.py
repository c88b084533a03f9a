"""``tumourmimic twin``: the digital twin on its own (open-loop valve-step demo)."""

from __future__ import annotations

import time
from pathlib import Path

import click

from tumourmimic.cli.motion_options import output_path
from tumourmimic.cli.types import Number
from tumourmimic.errors import ResultsFileError
from tumourmimic.io import strict_json
from tumourmimic.io.atomic import atomic_path
from tumourmimic.rig.params import VALVE_NAMES


def _demo_figure(result, cylinder: int, chamber: int, valve: str, u_step: float,
                 t_step: float, p_supply: float, p_amb: float):
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from tumourmimic.twin import P_A, P_B, SPOOL_A, SPOOL_B, X

    t = result.t_s
    st = result.states[:, cylinder]
    fig = Figure(figsize=(8.0, 7.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax_u, ax_p, ax_x = fig.subplots(3, 1, sharex=True, height_ratios=[1, 2, 2])
    name = f"cylinder {cylinder + 1}"
    fig.suptitle(f"Digital twin, open loop: valve {valve} stepped to {u_step:+.2f} "
                 f"at t = {t_step:g} s, all other valves closed")

    u_cmd = np.concatenate([result.u[:, 2 * cylinder + chamber], [result.u[-1, 2 * cylinder
                                                                              + chamber]]])
    ax_u.step(t, u_cmd, where="post", color="0.5", lw=1.2, label=f"input u_{valve}")
    ax_u.plot(t, st[:, SPOOL_A if chamber == 0 else SPOOL_B], color="C3", lw=1.5,
              label=f"spool {valve}")
    ax_u.set_ylabel("valve input (-)")
    ax_u.set_ylim(-0.1, max(1.0, u_step) * 1.1 if u_step >= 0 else 0.1)
    ax_u.legend(loc="center right", fontsize=9)
    ax_u.grid(alpha=0.3)

    gauge = 1e-5
    ax_p.plot(t, (st[:, P_A] - p_amb) * gauge, color="C0", lw=1.8, label=f"chamber {cylinder + 1}A")
    ax_p.plot(t, (st[:, P_B] - p_amb) * gauge, color="C1", lw=1.8, label=f"chamber {cylinder + 1}B")
    ax_p.axhline((p_supply - p_amb) * gauge, color="k", ls="--", lw=1.0, label="supply")
    ax_p.set_ylabel("pressure (bar gauge)")
    ax_p.legend(loc="center right", fontsize=9)
    ax_p.grid(alpha=0.3)

    ax_x.plot(t, st[:, X] * 1e3, color="C2", lw=1.8, label=f"{name} piston (true)")
    stroke = result.stroke_m * 1e3
    ax_x.axhline(stroke, color="k", ls=":", lw=1.0, label="end stops (0, stroke)")
    ax_x.axhline(0.0, color="k", ls=":", lw=1.0)
    ax_x.set_ylabel("piston position x (mm)")
    ax_x.set_xlabel("time t (s)")
    ax_x.set_ylim(-2.0, stroke + 2.0)
    ax_x.legend(loc="center right", fontsize=9)
    ax_x.grid(alpha=0.3)
    return fig


class _DemoResult:
    def __init__(self, sim, stroke_m: float):
        self.t_s = sim.t_s
        self.u = sim.u
        self.states = sim.states
        self.stroke_m = stroke_m


@click.group("twin", invoke_without_command=True)
@click.pass_context
@click.option("--demo", is_flag=True, help="Run the open-loop valve-step demo.")
@click.option("--plot", "plot_path", metavar="FILE.png", default=None,
              help="Write the demo figure to this PNG file.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.option("--rig", "rig_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Rig TOML file (default: the shipped rig).")
@click.option("--valve", type=click.Choice(VALVE_NAMES), default="3A", show_default=True,
              help="Valve to step.")
@click.option("--input", "u_step", type=Number(-1.0, 1.0), default=0.5,
              show_default=True, help="Valve input after the step (+ fills, - vents).")
@click.option("--duration", type=Number(0.2, 30.0, unit="s"), default=1.0,
              show_default=True, help="Simulated time, s.")
def twin(ctx: click.Context, demo: bool, plot_path: str | None, as_json: bool,
         rig_path: Path | None,
         valve: str, u_step: float, duration: float) -> None:
    """Digital twin of the rig: open-loop valve-step demo (pressures in bar gauge, mm).

    Subcommands (``tumourmimic twin SUBCOMMAND``) use the twin in other roles; they are
    listed in :data:`tumourmimic.cli.commands.TWIN_SUBCOMMANDS`.
    """
    if ctx.invoked_subcommand is not None:
        return
    if not demo:
        raise click.UsageError("nothing to do: add --demo (optionally --plot FILE.png, --json)")
    import numpy as np

    from tumourmimic.rig import load_rig
    from tumourmimic.twin import DEFAULT_STEP_S, P_A, P_B, X, simulate_valve_sequence

    plot_file = output_path(plot_path, "--plot", (".png",))
    params = load_rig(rig_path)
    k = VALVE_NAMES.index(valve)
    cylinder, chamber = divmod(k, 2)
    dt, t_step = 1e-3, 0.1
    n = round(duration / dt)
    u = np.zeros((n, 6))
    u[round(t_step / dt):, k] = u_step
    wall = time.perf_counter()
    sim = simulate_valve_sequence(params, u, dt, step_s=DEFAULT_STEP_S, seed=0)
    wall = time.perf_counter() - wall

    st = sim.states[:, cylinder]
    pn = params.pneumatics
    p_amb = pn.ambient_pressure_pa
    moved = st[:, X] - st[0, X]
    first_move = np.nonzero(np.abs(moved) > 1e-4)[0]
    summary = {
        "valve": valve,
        "input": u_step,
        "step_time_s": t_step,
        "duration_s": duration,
        "integration_step_s": DEFAULT_STEP_S,
        "final_pressure_a_bar_gauge": float((st[-1, P_A] - p_amb) * 1e-5),
        "final_pressure_b_bar_gauge": float((st[-1, P_B] - p_amb) * 1e-5),
        "start_position_mm": float(st[0, X] * 1e3),
        "final_position_mm": float(st[-1, X] * 1e3),
        "max_speed_mm_s": float(np.max(np.abs(st[:, 1])) * 1e3),
        "motion_onset_s": float(sim.t_s[first_move[0]]) if first_move.size else None,
        "wall_time_s": wall,
    }
    if plot_file is not None:
        fig = _demo_figure(_DemoResult(sim, params.cylinders[cylinder].stroke_m), cylinder,
                           chamber, valve, u_step, t_step, pn.supply_pressure_pa, p_amb)
        try:
            # a reader never sees a half-written PNG; a failed render leaves an old one
            with atomic_path(plot_file) as tmp:
                fig.savefig(tmp, format="png", dpi=130)
        except ResultsFileError as err:   # the folder refuses the temporary file
            raise ResultsFileError(f"cannot write the figure: {err.source}: {err.message}",
                                   source="--plot") from None
        except OSError as err:
            raise ResultsFileError(f"cannot write the figure: {err.strerror or err}",
                                   source="--plot") from None
        summary["plot"] = str(plot_file)
    if as_json:
        click.echo(strict_json.dumps(summary, indent=2))
        return
    onset = summary["motion_onset_s"]
    click.echo(f"twin demo: valve {valve} -> {u_step:+.2f} at t = {t_step:g} s, "
               f"{duration:g} s simulated (RK4, {DEFAULT_STEP_S * 1e3:g} ms) in {wall:.2f} s wall "
               "(incl. loading the compiled kernels)")
    click.echo(f"  chamber {cylinder + 1}A: {summary['final_pressure_a_bar_gauge']:.3f} bar gauge, "
               f"chamber {cylinder + 1}B: {summary['final_pressure_b_bar_gauge']:.3f} bar gauge "
               f"at the end")
    click.echo(f"  piston {cylinder + 1}: {summary['start_position_mm']:.2f} mm -> "
               f"{summary['final_position_mm']:.2f} mm, peak speed "
               f"{summary['max_speed_mm_s']:.1f} mm/s, moving from "
               + (f"t = {onset:.3f} s" if onset is not None else "never"))
    if plot_path is not None:
        click.echo(f"  figure: {plot_path}")
