"""A console run: the closed loop in its own process, live data out, commands in.

The web server never runs the loop itself. :class:`LiveRun` starts :func:`worker_main` in
a separate process (``spawn``: no inherited server threads), which runs
:func:`~tumourmimic.experiment.runner.run_experiment` with a chunk hook. After every chunk
(:data:`CHUNK_S` of simulated time) the hook

1. reads the operator's commands (pause, resume, stop, e-stop);
2. waits until the chunk is due on the wall clock (:class:`~tumourmimic.console.pacing.Pacer`);
3. sends a decimated copy of the chunk (:data:`DISPLAY_HZ`) to the server;
4. at the end of a trial sends the trial's RMS and maximum error (true state, the run's
   scored samples) and, when a pause was asked for, waits there until resumed.

An e-stop sets an event the pacing wait listens to, so the hook returns ``"estop"`` at
once; the loop goes to the safe state (all valves closed, reference frozen) from its next
sample, at most one chunk (20 ms of simulated time) after the press. On a twin a pause
freezes the simulation at the trial boundary (the twin waits in its exact state; no
number changes). After the run the worker writes the results folder and its QA record
(``report.html``), then reports the summary.

With an I/O box (``console --io udp://HOST:PORT``) the worker hands the runner the remote
plant of ``tumourmimic run --io`` (:func:`~tumourmimic.realtime.cli_support.open_remote_plant`):
the same controllers, ILC, supervisor and results folder, the plant on the other side of
the UDP link. The pacing then depends on the box:

- a wall-clock box (a real rig, ``twin serve`` without ``--lockstep``) is paced by its own
  clock, so the console does not pace again (the chunks are shown as they come), and a
  pause between trials is declined: the real-time loop keeps the rig under control between
  two trials for milliseconds, not for an operator's pause (the next trial would start
  with the held cycles), so on such a box the run can be stopped, not paused;
- a lock-step box advances only when the host sends a command: it is paced like the twin,
  and a pause halts it exactly at the trial boundary.

An e-stop latches the loop's safe state, whose command frames clear ENABLE: the box closes
every valve. A box that stops answering ends the run as a detected ``box-lost`` fault
(the banner says where and when). A box without the evaluation channel (a real rig) has no
true state: the live "true" line and the per-trial errors are then those of the sensors,
and the page and ``summary.json`` (``error_basis``) say so.

A server-side reader thread drains the worker's messages into a :class:`RunState` that
every browser tab reads: a closed tab changes nothing, two tabs see the same run. The
messages go through a pipe that the worker writes in its own thread (no queue feeder
thread): against a wall-clock box the loop's real-time thread shares the interpreter lock
with the threads of the worker process, and a feeder thread, of ordinary priority,
preempted while it holds the lock, stalls the loop for milliseconds (late cycles).
"""

from __future__ import annotations

import collections
import dataclasses
import datetime as _dt
import multiprocessing as mp
import queue
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: Simulated time per chunk of the closed loop, s (also the e-stop's longest latency).
CHUNK_S = 0.02
#: Rate of the points sent to the browser, Hz.
DISPLAY_HZ = 25.0
#: Seconds of live history kept for the plots.
HISTORY_S = 8.0


@dataclass(frozen=True)
class RunRequest:
    """What the operator asked for (motion options as the CLI's texts)."""

    source: str = "seppenwoolde"
    motion_opts: dict[str, Any] = field(default_factory=dict)
    duration_s: float | None = None
    controller: str = "cascaded"
    ilc: str = "heuristic"
    trials: int = 3
    seed: int = 0
    sensor_noise: bool = True
    mismatch: bool = True
    faults: tuple[str, ...] = ()
    speed: float | None = 1.0
    out_dir: str = ""
    #: ``udp://HOST:PORT`` of an I/O box to run against instead of the twin
    io_url: str | None = None
    #: valve map TOML for the cascaded controller (``identify --out``), or None
    valves_path: str | None = None


def _bar_gauge(p_pa: np.ndarray) -> np.ndarray:
    return (p_pa - 101325.0) * 1e-5


_CHUNK_ROWS = ("t_s", "r_ref", "x_d", "sensors", "u", "x_true", "p_true")


def _rows(chunk: Any, index: np.ndarray) -> Any:
    """The chunk reduced to the rows ``index`` (its derived positions computed for those)."""
    return dataclasses.replace(chunk, **{
        n: None if getattr(chunk, n) is None else getattr(chunk, n)[index] for n in _CHUNK_ROWS})


def _joined(chunks: list[Any]) -> Any:
    """Consecutive chunks of one piece as one chunk."""
    first = chunks[0]
    return dataclasses.replace(first, **{
        n: None if getattr(first, n) is None else np.concatenate([getattr(c, n) for c in chunks])
        for n in _CHUNK_ROWS})


#: What the Run page (or the console's command line) calls the library parameters an error
#: may name, as its source or in backquotes (see :func:`message_for_the_page`).
PAGE_NAMES: dict[str, str] = {
    "trials": "'trials'",
    "seed": "'seed'",
    "faults": "'inject a fault' / 'fault at t'",
    "valves_path": "'tumourmimic console --valves'",
    "io_url": "'tumourmimic console --io'",
    # the page offers no such switch: a late fault is a command-line choice
    "allow_late_faults": "'tumourmimic run --allow-late-faults' (not on this page)",
}


def message_for_the_page(err: Any) -> str:
    """A library error as the Run page shows it: its parameters named as the page names
    them (:data:`PAGE_NAMES`), any other backquoted parameter as plain text."""
    from tumourmimic.cli.error_line import renamed_for_user

    out = renamed_for_user(err, PAGE_NAMES, PAGE_NAMES)
    return str(out).replace("`", "")


def worker_main(req: RunRequest, events: Any, control: Any, estop: Any) -> None:
    """Run ``req`` (in the worker process); every message goes to ``events`` (a pipe)."""
    def send(kind: str, **data: Any) -> None:
        events.send({"type": kind, **data})

    try:
        _run(req, send, control, estop)
    except Exception as err:  # reported to the page, not swallowed
        from tumourmimic.errors import TumourMimicError

        if isinstance(err, TumourMimicError):
            send("error", message=message_for_the_page(err))
        else:
            send("error", message=f"internal error: {err!r}", detail=traceback.format_exc())


def _run(req: RunRequest, send: Any, control: Any, estop: Any) -> None:
    from tumourmimic.cli.motion_options import build_motion
    from tumourmimic.control.parameters import load_controller_params
    from tumourmimic.control.valve_map import check_map_fits_rig, load_valve_map
    from tumourmimic.experiment.runner import RunSettings
    from tumourmimic.rig import load_rig
    from tumourmimic.rig.mismatch import ParameterMismatch
    from tumourmimic.twin.faults import parse_fault

    send("status", text="preparing the run" + (
        f" (connecting to the I/O box at {req.io_url})" if req.io_url else
        " (valve identification on the twin)"))
    choice = build_motion(req.source, dict(req.motion_opts), req.seed)
    nominal = load_rig()
    params = load_controller_params()
    valve_map = None
    if req.valves_path:
        valve_map = load_valve_map(req.valves_path)
        check_map_fits_rig(valve_map, nominal, req.valves_path)
    faults = tuple(parse_fault(f) for f in req.faults)
    settings = RunSettings(
        controller=req.controller, ilc=req.ilc, trials=req.trials, seed=req.seed,
        sensor_noise=req.sensor_noise,
        mismatch=ParameterMismatch() if req.mismatch else ParameterMismatch.none(),
        controller_params=params, start_s=choice.start_s, duration_s=req.duration_s,
        record=True, faults=faults, valve_map=valve_map)
    plant = None
    if req.io_url:
        from tumourmimic.realtime.cli_support import open_remote_plant

        plant = open_remote_plant(req.io_url, faults=faults)
    try:
        _run_on(req, send, control, estop, choice, nominal, settings, params, plant)
    finally:
        if plant is not None:
            plant.close()  # BYE: the box closes its valves (nothing to say to a lost one)


def _run_on(req: RunRequest, send: Any, control: Any, estop: Any, choice: Any, nominal: Any,
            settings: Any, params: Any, plant: Any) -> None:
    from tumourmimic.console.pacing import Pacer
    from tumourmimic.experiment.outputs import write_run_outputs
    from tumourmimic.experiment.runner import run_experiment
    from tumourmimic.experiment.schedule import Schedule
    from tumourmimic.report.qa import report_run

    schedule = Schedule(choice.motion, params.rates.control_rate_hz, req.trials,
                        start_s=choice.start_s, duration_s=req.duration_s)
    dt = schedule.dt_s
    scored = schedule.trial(1).scored.astype(bool)
    n_trial = schedule.trial_samples
    step = max(1, round(1.0 / (DISPLAY_HZ * dt)))
    pacer = Pacer(req.speed, wake=estop)
    flags = {"pause": False, "stop": False}
    # what the box is, known once its loop has said hello (None: the twin)
    box: dict[str, Any] = {"seen": plant is None, "paced": False, "sensors_only": False}

    def learn_box() -> None:
        if box["seen"] or not plant.loops:
            return
        loop = plant.loops[-1]
        box.update(seen=True, paced=not loop.lockstep, sensors_only=not loop.evaluation)
        if box["paced"]:
            pacer.speed = None  # the box's clock paces the run: do not pace it again
            if flags["pause"]:
                flags["pause"] = False
                send("status", text="running (a wall-clock box cannot pause between "
                     "trials: stop the run instead)", paused=False)
        send("plant", url=req.io_url, mode="paced" if box["paced"] else "lock-step",
             rig_id=loop.ack.rig_id, scored_on="sensors" if box["sensors_only"] else "true")
    acc: dict[int, list[Any]] = {}  # trial -> its chunks so far

    def read_commands() -> None:
        while True:
            try:
                cmd = control.get_nowait()
            except queue.Empty:
                return
            if cmd == "pause" and box["paced"]:
                send("status", text="running (a wall-clock box cannot pause between trials: "
                     "stop the run instead)", paused=False)
            elif cmd in ("pause", "resume"):
                flags["pause"] = cmd == "pause"
                send("status", text="pause requested: the run halts after this trial"
                     if cmd == "pause" else "running")
            elif cmd == "stop":
                flags["stop"] = True
                send("status", text="stop requested: this trial ends, then the lead-out")

    def estop_now(chunk: Any, t_s: float) -> str:
        where = f"trial {chunk.trial}" if chunk.piece == "trial" else chunk.piece
        send("estop", t_s=t_s, where=where)
        return "estop"

    def on_chunk(chunk: Any) -> str | None:
        learn_box()
        read_commands()
        t_end = float(chunk.t_s[-1]) + dt
        if estop.is_set():
            return estop_now(chunk, t_end)
        late = pacer.wait_until(t_end)
        if estop.is_set():
            return estop_now(chunk, t_end)
        # the live plots: every step-th sample of the run (a chunk may hold none of them).
        # Positions are mapped for those rows only, and a trial's error once at its end:
        # the mapping is the hook's costliest part, and against a wall-clock box the hook
        # shares the interpreter lock with the real-time loop.
        sl = np.flatnonzero(np.round(chunk.t_s / dt).astype(np.int64) % step == 0)
        if sl.size:
            shown = _rows(chunk, sl)
            r_meas = shown.r_meas
            # a box without the evaluation channel: the sensors are all there is
            r_true = r_meas if box["sensors_only"] else shown.r_true
            send("chunk", t=shown.t_s.copy(), piece=chunk.piece, trial=chunk.trial,
                 r_ref=shown.r_ref * 1e3, r_true=r_true * 1e3, r_meas=r_meas * 1e3,
                 p_bar=_bar_gauge(shown.p_meas), u=shown.u.copy(),
                 safe_state=bool(chunk.safe_state), due_wall=time.time() - late, late_s=late)
        if chunk.piece == "trial" and not chunk.safe_state:
            parts = acc.setdefault(chunk.trial, [])
            parts.append(chunk)  # views of the run's buffers, which never change again
            if sum(len(c.t_s) for c in parts) >= n_trial:
                whole = _joined(parts)
                del acc[chunk.trial]
                r = whole.r_meas if box["sensors_only"] else whole.r_true
                e = np.linalg.norm(r - whole.r_ref, axis=1)[scored[:len(r)]] * 1e3
                send("trial", trial=chunk.trial,
                     rms_mm=float(np.sqrt(np.mean(e * e))) if e.size else 0.0,
                     max_mm=float(np.max(e)) if e.size else 0.0)
                if flags["pause"] and chunk.trial < req.trials and not flags["stop"]:
                    _pause(chunk.trial)
        if flags["stop"]:
            return "stop"
        return None

    def _pause(trial: int) -> None:
        send("status", text=f"paused after trial {trial}", paused=True)
        w0 = time.monotonic()
        while flags["pause"] and not flags["stop"] and not estop.is_set():
            estop.wait(0.05)
            read_commands()
        pacer.add_pause(time.monotonic() - w0)
        send("status", text="running", paused=False)

    def progress(stage: str, done: int) -> None:
        if stage == "identified":
            send("status", text="running")

    result = run_experiment(choice.motion, nominal, settings, progress=progress,
                            on_chunk=on_chunk, chunk_s=CHUNK_S, plant=plant)
    send("status", text="writing the results and the QA record")
    out = Path(req.out_dir)
    written = write_run_outputs(result, out)
    summary = result.summary()
    try:
        report_run(out, out / "report.html")
        written.append(out / "report.html")
    except Exception as err:  # a run without scored samples still has its files
        send("status", text=f"no QA record: {err}")
    send("done", summary=summary, out_dir=str(out),
         files=[p.name for p in written])


@dataclass
class RunState:
    """What every tab shows about the current (or last) run; guarded by ``lock``."""

    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    request: RunRequest | None = None
    status: str = "idle"
    running: bool = False
    paused: bool = False
    started_utc: str = ""
    #: the last :data:`HISTORY_S` of chunks, each a dict of arrays (t, r_ref, ...)
    history: collections.deque = field(default_factory=lambda: collections.deque(
        maxlen=int(HISTORY_S / CHUNK_S)))
    piece: str = ""
    trial: int = 0
    safe_state: bool = False
    last_due_wall: float = 0.0
    chunks: int = 0
    trials: list[dict[str, Any]] = field(default_factory=list)
    banner: str = ""
    error: str = ""
    summary: dict[str, Any] | None = None
    out_dir: str = ""
    files: list[str] = field(default_factory=list)
    #: the I/O box once connected (url, mode, rig_id, scored_on), None on the twin
    plant: dict[str, Any] | None = None

    def snapshot(self) -> dict[str, Any]:
        """A consistent copy for one refresh of a page (history as concatenated arrays)."""
        with self.lock:
            chunks = list(self.history)
            hist = ({k: np.concatenate([c[k] for c in chunks]) for k in _SERIES}
                    if chunks else None)
            return {"status": self.status, "running": self.running, "paused": self.paused,
                    "history": hist, "piece": self.piece,
                    "trial": self.trial, "safe_state": self.safe_state,
                    "lag_s": (time.time() - self.last_due_wall) if self.last_due_wall
                    else None, "chunks": self.chunks, "trials": list(self.trials),
                    "banner": self.banner, "error": self.error, "summary": self.summary,
                    "out_dir": self.out_dir, "files": list(self.files),
                    "request": self.request, "plant": self.plant}


class LiveRun:
    """The server's handle on at most one run at a time (shared by every tab)."""

    def __init__(self) -> None:
        self.state = RunState()
        self._ctx = mp.get_context("spawn")
        self._proc: Any = None
        self._control: Any = None
        self._estop: Any = None
        self._reader: threading.Thread | None = None

    @property
    def busy(self) -> bool:
        """True while a worker runs."""
        return self._proc is not None and self._proc.is_alive()

    def start(self, req: RunRequest) -> None:
        """Start ``req`` in a new worker process; refused while one runs."""
        if self.busy:
            raise RuntimeError("a run is under way")
        events, to_server = self._ctx.Pipe(duplex=False)
        self._control = self._ctx.Queue()
        self._estop = self._ctx.Event()
        fresh = RunState(request=req, status="starting the worker", running=True,
                         started_utc=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
                         out_dir=req.out_dir)
        self.state = fresh
        self._proc = self._ctx.Process(target=worker_main, name="tumourmimic-console-run",
                                       args=(req, to_server, self._control, self._estop),
                                       daemon=True)
        self._proc.start()
        to_server.close()  # the worker holds the writing end: its exit ends the pipe
        self._reader = threading.Thread(target=self._read, args=(events, self._proc, fresh),
                                        name="tumourmimic-console-reader", daemon=True)
        self._reader.start()

    def command(self, cmd: str) -> None:
        """``"pause"``, ``"resume"``, ``"stop"`` or ``"estop"`` to the current run."""
        if not self.busy:
            return
        if cmd == "estop":
            self._estop.set()
            with self.state.lock:
                self.state.banner = ("E-STOP pressed: safe state requested (all valves "
                                     "closed, reference frozen)")
            return
        self._control.put(cmd)
        if cmd in ("pause", "resume"):
            with self.state.lock:
                self.state.paused = cmd == "pause"

    def shutdown(self, timeout_s: float = 10.0) -> None:
        """E-stop a run still under way and wait for its worker (server shutdown)."""
        if self.busy:
            self._estop.set()
            self._proc.join(timeout_s)
            if self._proc.is_alive():
                self._proc.terminate()

    @staticmethod
    def _read(events: Any, proc: Any, st: RunState) -> None:
        done = False
        while True:
            try:
                if not events.poll(0.25):
                    if proc.is_alive():
                        continue
                    if not events.poll(0):
                        break
                msg = events.recv()
            except (EOFError, OSError):  # the worker has ended and everything is read
                break
            _apply(st, msg)
            if msg["type"] in ("done", "error"):
                done = True
        events.close()
        proc.join(5.0)
        with st.lock:
            st.running = False
            st.paused = False
            if not done and not st.error:
                st.error = f"the run's worker ended unexpectedly (exit code {proc.exitcode})"
                st.banner = st.banner or st.error
            if st.status not in ("finished",) and not st.error:
                st.status = "finished"


_SERIES = ("t", "r_ref", "r_true", "r_meas", "p_bar", "u")


def _apply(st: RunState, msg: dict[str, Any]) -> None:
    kind = msg["type"]
    with st.lock:
        if kind == "status":
            st.status = msg["text"]
            if "paused" in msg:
                st.paused = bool(msg["paused"])
        elif kind == "chunk":
            st.history.append({k: msg[k] for k in _SERIES})
            st.piece, st.trial = msg["piece"], msg["trial"]
            st.last_due_wall = msg["due_wall"]
            st.chunks += 1
            if msg["safe_state"] and not st.safe_state:
                st.safe_state = True
                st.banner = st.banner or "SAFE STATE: all valves closed, reference frozen"
        elif kind == "plant":
            st.plant = {k: msg[k] for k in ("url", "mode", "rig_id", "scored_on")}
        elif kind == "estop":
            st.safe_state = True
            st.banner = (f"E-STOP at t = {msg['t_s']:.3f} s ({msg['where']}): SAFE STATE, all "
                         "valves closed, reference frozen")
        elif kind == "trial":
            st.trials.append({"trial": msg["trial"], "rms_mm": msg["rms_mm"],
                              "max_mm": msg["max_mm"]})
        elif kind == "done":
            st.summary = msg["summary"]
            st.out_dir = msg["out_dir"]
            st.files = msg["files"]
            st.status = "finished"
            st.banner = _banner(msg["summary"]) or st.banner
        elif kind == "error":
            st.error = msg["message"]
            st.status = "failed"
            st.banner = f"the run was refused or failed: {msg['message']}"


def _banner(summary: dict[str, Any]) -> str:
    """What ended the run early, where and when (empty for a complete run)."""
    fault = summary.get("fault") or {}
    det = fault.get("detected")
    if det:
        delay = fault.get("detection_delay_s")
        after = f", {delay * 1e3:.0f} ms after the injection" if delay is not None else ""
        return (f"FAULT DETECTED at t = {float(det['t_s']):.3f} s{after}: {det['name']} "
                f"({det['channel']}): {det['detail']}. SAFE STATE: all valves closed, "
                "reference frozen.")
    stop = summary.get("stopped")
    if stop:
        # the completed trials themselves: a stop lets the trial under way finish
        done = len(summary.get("trials") or [])
        where = f"{stop['piece']}{' ' + str(stop['trial']) if stop.get('trial') else ''}"
        if stop.get("action") == "estop":
            return (f"E-STOP at t = {float(stop['t_s']):.3f} s in {where}: SAFE STATE "
                    f"(all valves closed, reference frozen); {done} of "
                    f"{stop['trials_requested']} trials completed")
        return (f"stopped by the operator at t = {float(stop['t_s']):.3f} s in {where}; "
                f"{done} of {stop['trials_requested']} trials completed")
    return ""
