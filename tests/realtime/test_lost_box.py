"""A paced run whose box dies or freezes mid-run: lost within 10 ms, complete files.

The detection latency is read from the runner's own report (``fault.detected``:
``after_last_frame_ms``, the host's time from the last valid sensor frame to the trip),
not from a wall-clock race between the test and the runner. A killed box's port answers
a command with "connection refused" once the kernel has closed it; a frozen box (SIGSTOP:
its port stays open, nothing answers) is caught by the protocol's timeout,
``LOST_AFTER_S`` (8 ms) after the last frame, checked once per cycle: either way within
``LOST_AFTER_S`` + 2 cycles = 10 ms. In lock-step (not paced) only the refusal ends it.
"""

from __future__ import annotations

import json
import os
import signal

import pytest
from boxproc import serve

from tumourmimic.realtime.loop import LOCKSTEP_LOST_AFTER_S, LOST_AFTER_S

#: One control period, ms.
T_MS = 1.0


@pytest.mark.parametrize(("mode", "sig"), [("paced", signal.SIGKILL), ("paced", signal.SIGSTOP),
                                           ("lock-step", signal.SIGKILL)],
                         ids=["paced-killed", "paced-frozen", "lockstep-killed"])
def test_a_lost_box_is_seen_within_10_ms_with_complete_files(tmp_path, mode, sig):
    from tumourmimic.control.identification import nominal_valve_map
    from tumourmimic.experiment.outputs import write_run_outputs
    from tumourmimic.experiment.runner import RunSettings, run_experiment
    from tumourmimic.motion import make_model
    from tumourmimic.realtime.loop import RemotePlant
    from tumourmimic.rig import load_rig

    nominal = load_rig()
    settings = RunSettings(trials=3, seed=0, valve_map=nominal_valve_map(nominal))
    # What is tested is the lost box, not the machine's load: a long box watchdog and no
    # late-cycle trips, so that only the loss of the box can end the run.
    box_args = ("--watchdog-ms", "200") if mode == "paced" else ("--lockstep",)
    with serve("--seed", "0", *box_args) as (url, proc):
        def progress(stage, done):
            if stage == "trial" and done == 1:  # after the first trial: the box goes
                os.kill(proc.pid, sig)

        plant = RemotePlant(url, late_streak=10**9)
        try:
            result = run_experiment(make_model("seppenwoolde"), nominal, settings,
                                    progress=progress, plant=plant)
        finally:
            plant.close()
            if proc.poll() is None:  # a frozen box: SIGKILL works on a stopped process
                proc.kill()
    det = result.trip
    assert result.ended_by_fault and len(result.trials) == 1, det
    assert det["name"] == "box-lost"
    if mode == "lock-step":
        # the time from the unanswered command to the trip: the command is resent every
        # RESEND_S until the kernel has closed the dead box's port and refuses it (tens of
        # ms on a loaded machine); a lock-step box is not paced, so its timeout is long
        assert "connection refused" in det["detail"]
        after = det["after_last_command_ms"]
        print(f"lock-step: lost box detected {after:.2f} ms after the last command")
        assert after <= LOCKSTEP_LOST_AFTER_S * 1e3
    else:
        assert det["timeout_ms"] == LOST_AFTER_S * 1e3
        after = det["after_last_frame_ms"]
        print(f"{signal.Signals(sig).name}: lost box detected {after:.2f} ms after the "
              f"last frame (load {os.getloadavg()[0]:.2f})")
        if sig == signal.SIGKILL:  # refused (once the kernel has closed the port) or timed out
            assert after <= LOST_AFTER_S * 1e3 + 2 * T_MS
        else:  # never before the timeout; caught at the first cycle check after it
            assert "port is closed" not in det["detail"]
            assert LOST_AFTER_S * 1e3 <= after <= LOST_AFTER_S * 1e3 + 2 * T_MS
    assert result.interrupted is not None and result.interrupted["trial"] == 2
    out = tmp_path / "results"
    write_run_outputs(result, out)
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["trials"]) == 1 and summary["fault"]["detected"]["name"] == "box-lost"
    assert len((out / "metrics.csv").read_text().strip().splitlines()) == 2
    assert summary["realtime"]["mode"] == mode
