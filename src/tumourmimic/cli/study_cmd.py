"""``tumourmimic study``: Monte Carlo over rig-parameter mismatch, run in parallel."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Any

import click

from tumourmimic.cli.motion_options import build_motion, run_motion_options
from tumourmimic.cli.options import (
    controller_option,
    force_option,
    ilc_option,
    json_option,
    mismatch_scale_option,
    results_folder_option,
    rig_option,
    seed_option,
    trials_option,
)
from tumourmimic.cli.types import Count
from tumourmimic.errors import ControllerParameterError, TumourMimicError
from tumourmimic.io import strict_json

DEFAULT_SAMPLES = 100
DEFAULT_WORST = 5
#: Most samples of one study, local workers.
MAX_SAMPLES = 100_000
MAX_WORKERS = 256


class SchedulerError(TumourMimicError):
    """The dask scheduler named by ``--scheduler`` cannot be used."""


def _dask_executor(address: str) -> tuple[Any, Any]:
    """Connect a dask.distributed client to ``address``; ``(client, its executor)``."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise SchedulerError(
            "needs the optional dask extra: pip install 'tumourmimic[study]' "
            "(dask[distributed])", source="--scheduler") from None
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError, ValueError) as err:
        raise SchedulerError(f"cannot connect to {address!r}: {err}".splitlines()[0],
                             source="--scheduler") from None
    return client, client.get_executor()


@click.command("study")
@run_motion_options
@controller_option("cascaded (flatness-based) or pid (baseline).")
@ilc_option()
@click.option("--samples", metavar="N", type=Count(1, MAX_SAMPLES), default=DEFAULT_SAMPLES,
              show_default=True, help="Mismatched rigs to draw.")
@trials_option("Trials per sample; the last is scored.")
@click.option("--workers", metavar="N", type=Count(1, MAX_WORKERS),
              help="Local worker processes (default: the number of CPUs; 1 runs in this "
              "process).")
@seed_option("Study seed: every sample's seed derives from it, and an --irregular motion "
             "is drawn from it.")
@click.option("--worst", metavar="K", type=Count(0, MAX_SAMPLES), default=DEFAULT_WORST,
              show_default=True, help="Worst samples to report.")
@rig_option()
@mismatch_scale_option("The study's mismatch ranges times K (default 1).")
@click.option("--scheduler", metavar="ADDRESS",
              help="Run on a dask.distributed scheduler (e.g. tcp://host:8786) instead of a "
              "local pool; needs the 'study' extra, and tumourmimic on the workers.")
@results_folder_option("study.json, samples.csv and histogram.png")
@force_option("Replace an existing --out folder as a whole.")
@json_option("Print one JSON object: percentiles and worst cases.")
def study(source: str, duration: float | None, controller: str, ilc: str, samples: int,
          trials: int, workers: int | None, seed: int, worst: int,
          rig_path: str | None, scheduler: str | None, out_dir: str | None, force: bool,
          as_json: bool, mismatch_scale: float | None = None, **motion_opts: Any) -> None:
    """Monte Carlo study over rig-parameter mismatch.

    Each sample draws a true rig from the nominal one (masses and friction +-50 %, valve
    conductances +-20 %, dead volumes +-30 %, supply pressure +-10 %, sensor noise
    +-50 %) and runs the motion with the controller and ILC on it. Reported: percentiles
    of the final trial's 3D RMS and maximum end-effector error (mm, twin's true state),
    the worst samples with their parameter factors, wall time. The same --seed gives the
    same numbers with any number of workers.
    """
    from tumourmimic.experiment.study import StudySettings, run_study, write_study_outputs
    from tumourmimic.rig import load_rig

    n_samples, n_trials, n_worst, seed_n, duration_s = samples, trials, worst, seed, duration
    if workers is not None and scheduler is not None:
        raise ControllerParameterError("the scheduler's workers run the samples; give "
                                       "--workers or --scheduler, not both", source="--workers")
    n_workers = workers if workers is not None else os.cpu_count() or 1
    nominal = load_rig(rig_path)
    choice = build_motion(source, motion_opts, seed_n, source_option="--motion")
    settings = StudySettings(controller=controller, ilc=ilc, samples=n_samples,
                             trials=n_trials, seed=seed_n, worst=n_worst,
                             start_s=choice.start_s, duration_s=duration_s)
    if mismatch_scale is not None:
        from dataclasses import replace as _replace

        settings = _replace(settings, mismatch=settings.mismatch.scaled(
            mismatch_scale))
    if out_dir is not None:
        from tumourmimic.io.atomic import check_output_path

        check_output_path(out_dir, "--out", force=force, directory=True)

    client, executor = _dask_executor(scheduler) if scheduler else (None, None)
    bar = None

    def progress(sample: Any, done: int, total: int) -> None:
        # the bar appears with the first finished sample: an error found while the study
        # is set up is the only line printed
        nonlocal bar
        if as_json:
            return
        if bar is None:
            bar = click.progressbar(length=n_samples, label="study", file=sys.stderr,
                                    show_pos=True, show_eta=True)
            bar.__enter__()
        bar.update(1)

    try:
        result = run_study(choice.motion, nominal, settings, workers=n_workers,
                           executor=executor, progress=progress)
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)
        if client is not None:
            client.close()

    from tumourmimic.cli import interrupts

    guard = interrupts.active()
    if guard is not None:
        guard.check()  # a signal a finaliser swallowed: nothing is written
    written = (write_study_outputs(result, out_dir, force=force) if out_dir is not None
               else [])
    if guard is not None:
        guard.check(f"the complete study was written to {out_dir}")
    if as_json:
        click.echo(strict_json.dumps(result.summary()))
        return
    _print(result.summary(), written)


def _print(summary: dict[str, Any], written: list[Path]) -> None:
    echo = click.echo
    echo(f"controller: {summary['controller']}, ILC: {summary['ilc']}, "
         f"{summary['samples']} samples x {summary['trials']} trials, seed {summary['seed']}")
    echo(f"motion: {summary['motion']}")
    echo(f"rig: {summary['rig']}; mismatch +-" + ", ".join(
        f"{k} {100 * v[1]:g} %" for k, v in summary["parameter_mismatch"].items()))
    echo(f"error: {summary['error_basis']}, mm")
    echo(f"  {'':14s} {'p5':>8s} {'p25':>8s} {'p50':>8s} {'p75':>8s} {'p95':>8s} "
         f"{'mean':>8s} {'max':>8s}")
    for key, label in (("final_rms_mm", "final RMS 3D"), ("final_max_mm", "final max 3D")):
        p = summary["percentiles"][key]
        echo(f"  {label:14s} " + " ".join(f"{p[k]:8.4f}" for k in (
            "p5", "p25", "p50", "p75", "p95", "mean", "max")))
    if summary["non_finite_samples"]:
        echo(f"  diverged (non-finite error), left out of the percentiles: samples "
             f"{summary['non_finite_samples']}")
    if summary["worst"]:
        echo("worst samples (factors furthest from nominal):")
    for w in summary["worst"]:
        far = sorted(w["factors"].items(), key=lambda kv: -abs(kv[1] - 1.0))[:4]
        guard = f", guard acted {len(w['guard_actions'])}x" if w["guard_actions"] else ""
        echo(f"  #{w['index']:<4d} seed {w['seed']:<10d} RMS {w['final_rms_mm']:.4f} mm, "
             f"max {w['final_max_mm']:.4f} mm, best trial {w['best_trial']}{guard}: "
             + ", ".join(f"{k} {v:.2f}" for k, v in far))
    if summary["sensitivity"]:
        echo("final RMS follows (Spearman rho): " + ", ".join(
            f"{s['factor']} {s['spearman_rho']:+.2f}" for s in summary["sensitivity"][:5]))
    compile_s = [w["compile_s"] for w in summary["worker_load"]]
    echo(f"{summary['samples']} samples in {summary['wall_s']:.1f} s wall "
         f"({summary['samples_per_s']:.3g} samples/s) on {summary['executor']}; numba "
         f"compile/cache load per worker {min(compile_s):.2f}-{max(compile_s):.2f} s")
    for path in written:
        echo(f"  wrote {path}")
