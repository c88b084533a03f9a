"""``tumourmimic run``: drive the digital twin through a motion with the controller and ILC.

Exit status: 0 for a completed run, 2 for a user error (one line on stderr),
:data:`EXIT_FAULT` (3) for a run the safety supervisor ended on a detected fault (the
report is printed, the results written so far are complete).
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import click

from tumourmimic.cli.error_line import EXIT_FAULT
from tumourmimic.cli.motion_options import build_motion, output_path, run_motion_options
from tumourmimic.cli.options import (
    controller_config_option,
    controller_option,
    force_option,
    ilc_option,
    io_option,
    json_option,
    mismatch_scale_option,
    no_mismatch_option,
    no_noise_option,
    profile_option,
    results_folder_option,
    rig_option,
    seed_option,
    trials_option,
    twin_mismatch,
    valves_option,
)
from tumourmimic.cli.types import Number
from tumourmimic.control.parameters import CascadedParams
from tumourmimic.errors import ControllerParameterError
from tumourmimic.io import strict_json
from tumourmimic.io.toml_schema import key_of


@click.command("run")
@run_motion_options
@controller_option("Cascaded flatness-based controller or PID baseline.")
@ilc_option()
@trials_option("Trials: periods or replays.")
@rig_option()
@controller_config_option()
@profile_option("Shipped controller tuning: lowest error, or both controllers under a common "
                "valve-activity limit.")
@click.option("--bandwidth", metavar="HZ",
              type=Number.of(key_of(CascadedParams, "outer_bandwidth_hz")),
              help="Outer (position) loop bandwidth, Hz.")
@click.option("--observer-bandwidth", metavar="HZ",
              type=Number.of(key_of(CascadedParams, "observer_bandwidth_hz")),
              help="Disturbance observer bandwidth, Hz.")
@click.option("--pressure-time-constant", metavar="MS",
              type=Number.of(key_of(CascadedParams, "pressure_time_constant_s")),
              help="Pressure-loop time constant, ms.")
@valves_option("Identified valve map (tumourmimic identify); default: identify on the twin "
               "before the run.")
@click.option("--save-learned", "save_learned", metavar="FILE.npz",
              help="Store the best learned correction.")
@click.option("--learned", "learned_path", metavar="FILE.npz",
              help="Start from a stored correction (same motion, rig and rate).")
@seed_option("Seed of mismatch, sensor noise, irregular motion.")
@no_noise_option()
@no_mismatch_option()
@mismatch_scale_option()
@click.option("--nominal-rig", "nominal_rig_path", metavar="FILE",
              help="Rig TOML the controller and its valve inverse take as nominal (e.g. "
              "from 'tumourmimic calibrate'); the twin stays as --rig/--seed choose it.")
@results_folder_option("results.h5, metrics.csv, summary.json and figures")
@force_option("Replace an existing --out folder (as a whole) or --save-learned file.")
@click.option("--fault", "fault_texts", metavar="NAME[:TARGET][@TIME_S]", multiple=True,
              help="Inject a fault into the twin (repeatable): pressure-dropout, "
              "pressure-freeze (target chamber 1A..3B, default 3A), encoder-skip (alpha or "
              "beta, default alpha), supply-loss, valve-stuck (valve 1A..3B, default 3A); "
              "TIME_S from the start of the run, default 2 s after the lead-in. A detected "
              "fault ends the run with exit status 3.")
@io_option("Drive the plant behind this I/O box on the wall clock (tumourmimic twin serve, "
           "or the rig's box) instead of the offline twin.")
@click.option("--allow-late-faults", is_flag=True,
              help="Accept a --fault time in the unscored lead-out or after the end of the "
              "run (refused otherwise; one after the end is reported 'not injected').")
@json_option()
def run(source: str, duration: float | None, controller: str, ilc: str, trials: int,
        rig_path: str | None, controller_path: str | None, profile: str,
        bandwidth: float | None,
        observer_bandwidth: float | None, pressure_time_constant: float | None,
        valves_path: str | None, save_learned: str | None, learned_path: str | None,
        seed: int, no_noise: bool, no_mismatch: bool, out_dir: str | None,
        force: bool, fault_texts: tuple[str, ...], allow_late_faults: bool, as_json: bool,
        mismatch_scale: float | None = None, nominal_rig_path: str | None = None,
        io_url: str | None = None,
        **motion_opts: Any) -> None:
    """Run the closed loop on the digital twin and report the tracking error.

    The twin (default rig with parameter mismatch and sensor noise) is driven through the
    motion by the chosen controller; with ILC every trial learns from the last. Errors
    are the end effector's, from the twin's TRUE state, in mm.
    """
    from tumourmimic.cli import interrupts
    from tumourmimic.control.valve_map import check_map_fits_rig, load_valve_map
    from tumourmimic.experiment.runner import RunSettings
    from tumourmimic.learning import storage
    from tumourmimic.rig import load_rig
    from tumourmimic.twin.faults import parse_fault

    faults = tuple(parse_fault(text) for text in fault_texts)
    n_trials, seed_n, duration_s = trials, seed, duration
    save_path = _checked_outputs(save_learned, learned_path, out_dir, force, ilc)

    nominal = load_rig(rig_path)
    params = _controller_params(controller_path, profile, {
        "outer_bandwidth_hz": bandwidth, "observer_bandwidth_hz": observer_bandwidth,
        "pressure_time_constant_s": pressure_time_constant})
    choice = build_motion(source, motion_opts, seed_n, source_option="--motion")
    valve_map = None
    if valves_path:
        valve_map = load_valve_map(valves_path)
        check_map_fits_rig(valve_map, nominal, valves_path)

    settings = RunSettings(
        controller=controller, ilc=ilc, trials=n_trials, seed=seed_n,
        sensor_noise=not no_noise,
        mismatch=twin_mismatch(no_mismatch, mismatch_scale),
        controller_rig=load_rig(nominal_rig_path) if nominal_rig_path else None,
        controller_params=params, valve_map=valve_map, start_s=choice.start_s,
        duration_s=duration_s, record=out_dir is not None, faults=faults,
        allow_late_faults=allow_late_faults,
    )
    ids = None
    if save_learned or learned_path:
        ids = _learned_ids(choice.motion, nominal, settings)
    if learned_path:
        assert ids is not None
        stored = storage.load_correction(learned_path, motion_id=ids[0], rig_id=ids[1],
                                         rate_hz=params.rates.control_rate_hz,
                                         n_samples=ids[2], periodic=ids[3])
        settings = replace(settings, learned_flag=stored.flag)

    guard = interrupts.active()
    result = _run_guarded(choice.motion, nominal, settings, io_url, faults, guard,
                          quiet=as_json)
    if guard is not None and guard.signum is not None:
        _interrupted(result, guard.signum, out_dir, force)

    written: list[Path] = []
    if out_dir is not None:
        from tumourmimic.experiment.outputs import write_run_outputs

        written = write_run_outputs(result, out_dir, force=force)
        if guard is not None:
            guard.check(f"the complete results were written to {out_dir}")
    if save_path is not None and result.learner is not None:
        assert ids is not None
        _save_learned(save_path, result, ids, params.rates.control_rate_hz, ilc, n_trials)
        written.append(save_path)

    summary = result.summary()
    if as_json:
        click.echo(strict_json.dumps(summary))
    else:
        _print(summary, written)
    if result.ended_by_fault:
        sys.exit(EXIT_FAULT)


def _run_guarded(motion: Any, nominal: Any, settings: Any, io_url: str | None,
                 faults: tuple[Any, ...], guard: Any, *, quiet: bool) -> Any:
    """The run on the twin, or on the box at ``io_url``, with a progress bar; a SIGINT /
    SIGTERM during the closed loop asks for an e-stop through ``guard``
    (:mod:`tumourmimic.cli.interrupts`). The box's link is closed whatever happens."""
    from tumourmimic.experiment.runner import run_experiment

    plant = None
    if io_url is not None:
        from tumourmimic.realtime.cli_support import open_remote_plant

        plant = open_remote_plant(io_url, faults=faults)
    bar = _ProgressBar(settings.trials + 1, quiet=quiet)
    try:
        return run_experiment(motion, nominal, settings, progress=bar.progress,
                              on_chunk=guard.chunk_hook if guard is not None else None,
                              plant=plant)
    finally:
        if plant is not None:
            plant.close()
        if guard is not None:
            guard.end_of_run()
        bar.close()


def _checked_outputs(save_learned: str | None, learned_path: str | None, out_dir: str | None,
                     force: bool, ilc: str) -> Path | None:
    # Refuse output paths before anything runs (a refused command changes nothing on
    # disk); returns the --save-learned path.
    from tumourmimic.io.atomic import check_output_path

    save_path = output_path(save_learned, "--save-learned", (".npz",))
    if save_path is not None:
        check_output_path(save_path, "--save-learned", force=force)
    if out_dir is not None:
        check_output_path(out_dir, "--out", force=force, directory=True)
    if (save_learned or learned_path) and ilc == "off":
        raise ControllerParameterError("needs ILC on (--ilc heuristic or norm-optimal)",
                                       source="--save-learned" if save_learned else "--learned")
    return save_path


def _controller_params(controller_path: str | None, profile: str,
                       overrides: dict[str, float | None]) -> Any:
    # The settings file or profile, with the options given on the command line: each
    # ``overrides`` entry is a field of CascadedParams (SI) and the option's value in the
    # file's unit; an error names the field, and the CLI the option.
    from tumourmimic.control.parameters import load_controller_params

    params = load_controller_params(controller_path, profile=profile)
    changes = {field: value * key_of(CascadedParams, field).scale
               for field, value in overrides.items() if value is not None}
    return params.with_cascaded(**changes) if changes else params


def _save_learned(path: Path, result: Any, ids: tuple[str, str, int, bool], rate_hz: float,
                  ilc: str, n_trials: int) -> None:
    # The best learned correction, with what it belongs to (motion, rig, rate, samples).
    from tumourmimic.learning import storage

    storage.save_correction(path, result.learner.best_flag(), storage.CorrectionMetadata(
        motion_id=ids[0], rig_id=ids[1], rate_hz=rate_hz, n_samples=ids[2],
        periodic=ids[3], algorithm=ilc, trials=n_trials,
        rms_mm=tuple(t.metrics.rms_mm for t in result.trials[-1:]),
        extra={"motion": result.schedule.motion.description, "rig": result.nominal.name}))


class _ProgressBar:
    """The run's progress bar on stderr, one step per finished stage.

    The bar appears with the first finished stage, so that an error found while the run
    is set up is the only line printed; ``quiet`` (``--json``) shows none.
    """

    def __init__(self, length: int, *, quiet: bool):
        self.length = length
        self.quiet = quiet
        self._bar: Any = None

    def progress(self, stage: str, done: int) -> None:
        if self.quiet:
            return
        if self._bar is None:
            self._bar = click.progressbar(length=self.length, label="running",
                                          file=sys.stderr, show_pos=True)
            self._bar.__enter__()
        self._bar.update(1)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.__exit__(None, None, None)


def _interrupted(result: Any, signum: int, out_dir: str | None, force: bool) -> None:
    """A signal came during the run: write the marked interrupted result, if any; raise."""
    from tumourmimic.cli.interrupts import Interrupted

    if result.stop is None or result.complete:
        # the run had ended by itself (or never got to run the closed loop)
        raise Interrupted(signum, "nothing written")
    result.stop["reason"] = Interrupted(signum).name
    stop = result.stop
    during = f"trial {stop['trial']}" if stop["trial"] else stop["piece"]
    where = "nothing written"
    if out_dir is not None:
        from tumourmimic.experiment.outputs import write_run_outputs

        write_run_outputs(result, out_dir, force=force)
        where = f"interrupted result (complete = false) written to {out_dir}"
    raise Interrupted(signum, f"run stopped at t = {stop['t_s']:g} s during {during}, "
                      f"safe state ({stop.get('safe_state')}); {len(result.trials)} of "
                      f"{result.settings.trials} trials complete; {where}")


def _learned_ids(motion: Any, nominal: Any, settings: Any) -> tuple[str, str, int, bool]:
    """Identify motion and rig for a stored correction: hashes of what defines them."""
    from tumourmimic.experiment.schedule import Schedule
    from tumourmimic.learning.storage import content_hash

    rate = (settings.controller_params.rates.control_rate_hz if settings.controller_params
            else 1000.0)
    schedule = Schedule(motion, rate, 1, start_s=settings.start_s,
                        duration_s=settings.duration_s)
    trial = schedule.trial(1)
    motion_id = f"{motion.description} #{content_hash(trial.flag_mm)[:16]}"
    from tumourmimic.rig.params import rig_identity

    # the rig's parameters, not its file name: the same rig read from another path is the
    # same rig
    rig_id = f"{nominal.name} #{rig_identity(nominal)}"
    return motion_id, rig_id, schedule.trial_samples, schedule.periodic


def _print(summary: dict[str, Any], written: list[Path]) -> None:
    echo = click.echo
    echo(f"controller: {summary['controller']}, ILC: {summary['ilc']}")
    echo(f"motion: {summary['motion']}")
    echo(f"rig: {summary['rig']} (seed {summary['seed']}, sensor noise "
         f"{'on' if summary['sensor_noise'] else 'off'})")
    echo(f"scoring: {summary['scoring']}")
    echo(f"error: {summary['error_basis']}, mm")
    echo(f"  {'trial':>5s} {'RMS 3D':>8s} {'max 3D':>8s}   {'RMS LR':>7s} {'RMS AP':>7s} "
         f"{'RMS CC':>7s}")
    for t in summary["trials"]:
        r = t["rms_axis_mm"]
        echo(f"  {t['trial']:5d} {t['rms_mm']:8.4f} {t['max_mm']:8.4f}   {r['LR']:7.4f} "
             f"{r['AP']:7.4f} {r['CC']:7.4f}")
    for ev in summary["ilc_events"]:
        echo(f"  ILC, after trial {ev['trial']}, axis {ev['axis'] + 1}: {ev['action']}: "
             f"{ev['detail']}")
    act = summary.get("valve_activity_last_trial")
    if act:
        echo(f"valves (last trial, worst valve): mean |du| {act['mean_abs_du']:.3f} per sample, "
             f"{act['reversals_per_s']:g} full reversals/s")
    echo(f"simulated {summary['simulated_s']:g} s in {summary['wall_s']:.1f} s wall "
         f"(valve identification {summary['identification_s']:.1f} s)")
    for path in written:
        echo(f"  wrote {path}")
    fault = summary.get("fault")
    if fault is not None:
        _print_fault(fault)


def _print_fault(fault: dict[str, Any]) -> None:
    """The fault report: what was injected, what was detected, when, the outcome."""
    echo = click.echo
    for f in fault["injected"]:
        tgt = f" on {f['target']}" if f["target"] else ""
        if f.get("status", "injected") == "injected":
            echo(f"fault injected: {f['name']}{tgt} at t = {f['t_s']:g} s")
        else:
            echo(f"fault NOT injected: {f['name']}{tgt} at t = {f['t_s']:g} s "
                 f"({f['status'].removeprefix('not injected: ')})")
    det = fault["detected"]
    if det is None:
        echo("fault detected: none" + (" (the run completed)" if fault["interrupted"] is None
                                       else ""))
        return
    delay = fault["detection_delay_s"]
    after = f", {delay * 1e3:.0f} ms after the injection" if delay is not None else ""
    echo(f"FAULT DETECTED at t = {det['t_s']:.3f} s{after}: {det['name']} "
         f"({det['channel']}): {det['detail']}")
    echo(f"safe state: {fault['safe_state']}, reference frozen; the run was ended")
    speed = fault["end_stop_hit_speed_mm_s"]
    echo("end stops: no piston touched a stop" if speed is None
         else f"end stops: a piston touched a stop at {speed:.1f} mm/s")
    cut = fault["interrupted"]
    if cut is not None:
        what = f"trial {cut['trial']}" if cut["trial"] else cut["piece"]
        echo(f"{what} interrupted (incomplete, {cut['recorded_s']:g} s recorded); the "
             f"completed trials above keep their metrics")
