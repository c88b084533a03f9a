"""``tumourmimic twin serve``: the digital twin as the rig's I/O box, over UDP.

Listed in :data:`tumourmimic.cli.commands.TWIN_SUBCOMMANDS`. The first line on stdout is
``listening on udp://HOST:PORT`` (flushed at once, so a parent process can read the port
when ``--port 0`` took any free one); events (sessions, watchdog) go to stderr. The
protocol: ``docs/io-protocol.md``.
"""

from __future__ import annotations

import signal
import sys

import click

from tumourmimic.cli.options import (
    mismatch_scale_option,
    no_mismatch_option,
    no_noise_option,
    rig_option,
    seed_option,
    twin_mismatch,
)
from tumourmimic.cli.types import Number


@click.command("serve")
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to bind.")
@click.option("--port", type=click.IntRange(0, 65535), default=0, show_default=True,
              help="UDP port (0: any free port; the first line of output names it).")
@rig_option()
@seed_option("Seed of the parameter mismatch and the sensor noise (as 'run --seed').")
@no_noise_option()
@no_mismatch_option()
@mismatch_scale_option("The default mismatch ranges times K (default 1), as 'run "
                       "--mismatch-scale': the same seed and K give the same true rig.")
@click.option("--fault", "fault_texts", metavar="NAME[:TARGET][@TIME_S]", multiple=True,
              help="Inject a fault as in 'run --fault'; TIME_S from the session's reset "
              "(default 6 s: 2 s after the default motion's lead-in).")
@click.option("--lockstep", is_flag=True,
              help="Advance one sample per command frame (deterministic, for tests) instead "
              "of the wall clock.")
@click.option("--watchdog-ms", type=Number(0.5, 1000.0, unit="ms"), default=5.0,
              show_default=True, help="Paced: no valid command for this long closes all "
              "valves until a new handshake.")
@click.option("--latency-ms", type=Number(0.0, 1000.0, unit="ms"), default=0.0,
              show_default=True, help="Delay every sensor frame by this much (fault test).")
@click.option("--loss", type=Number(0.0, 0.5), default=0.0, show_default=True,
              help="Fraction of sensor and command frames dropped (fault test).")
@click.option("--no-evaluation", is_flag=True,
              help="Send no evaluation block (the true state), as a real rig: the host "
              "scores the run on the sensors.")
@click.option("--rate", "rate_hz", type=Number(10.0, 10000.0, unit="Hz"), default=1000.0,
              show_default=True, help="Sample rate, Hz (the controller's rate).")
def serve(host: str, port: int, rig_path: str | None, seed: int, no_noise: bool,
          no_mismatch: bool, fault_texts: tuple[str, ...], lockstep: bool,
          watchdog_ms: float, latency_ms: float, loss: float, no_evaluation: bool,
          rate_hz: float, mismatch_scale: float | None) -> None:
    """Serve the twin as the rig's I/O box over UDP (until stopped with Ctrl-C or SIGTERM).

    The twin runs on the true rig ('run' draws the same one from --seed), sends a sensor
    frame per sample (readings, status, and an evaluation channel with the true state)
    and applies the command frames it gets back. 'tumourmimic run --io udp://HOST:PORT'
    is its client.
    """
    from tumourmimic.realtime.box import IOBox, SimulatedPlant, open_socket, rig_identity
    from tumourmimic.rig import load_rig
    from tumourmimic.rig.mismatch import apply_mismatch
    from tumourmimic.twin.faults import parse_fault

    faults = tuple(parse_fault(text) for text in fault_texts)
    nominal = load_rig(rig_path)
    true_rig = apply_mismatch(nominal, twin_mismatch(no_mismatch, mismatch_scale), seed)
    plant = SimulatedPlant(true_rig, seed=seed, sensor_noise=not no_noise, faults=faults,
                           dt_s=1.0 / rate_hz)
    plant.warm_up()  # compiles (or loads) the kernels before the first client arrives
    try:
        sock = open_socket(host, port)
    except OSError as exc:
        raise click.BadParameter(f"cannot bind udp://{host}:{port}: {exc.strerror or exc}",
                                 param_hint="--host/--port") from None
    box = IOBox(plant, sock, lockstep=lockstep, watchdog_s=watchdog_ms * 1e-3,
                latency_s=latency_ms * 1e-3, loss=loss, rig_id=rig_identity(nominal),
                loss_seed=seed + 1, realtime=not lockstep, evaluation=not no_evaluation)
    bound_host, bound_port = sock.getsockname()[:2]
    shown = f"[{bound_host}]" if ":" in bound_host else bound_host
    click.echo(f"listening on udp://{shown}:{bound_port}")
    sys.stdout.flush()
    mode = "lock-step" if lockstep else f"paced at {rate_hz:g} Hz, watchdog {watchdog_ms:g} ms"
    extras = [f"fault {f.label()}" for f in plant.faults]
    if latency_ms:
        extras.append(f"latency {latency_ms:g} ms")
    if loss:
        extras.append(f"loss {loss:g}")
    if no_evaluation:
        extras.append("no evaluation channel")
    box.log(f"twin serve: {nominal.name}, seed {seed}, {mode}"
            + (", " + ", ".join(extras) if extras else ""))

    stop = {"signal": 0}

    def _on_signal(signum, _frame):
        stop["signal"] = signum

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    try:
        box.serve(until=lambda: stop["signal"] != 0)
    finally:
        sock.close()
    st = box.stats
    if box.scheduler["cpu"] is not None or box.scheduler["sched_fifo"]:
        box.log(f"twin serve: served from cpu {box.scheduler['cpu']}, SCHED_FIFO "
                f"{'on' if box.scheduler['sched_fifo'] else 'not allowed'}")
    box.log(f"twin serve: stopped; {st['sessions']} session(s), {st['malformed']} malformed, "
            f"{st['stale']} stale, {st['late_cmds']} late and {st['lost_cmds']} lost "
            f"command frames, {st['watchdog_trips']} watchdog trip(s)")
    if stop["signal"]:
        sys.exit(128 + stop["signal"])
