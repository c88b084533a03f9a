"""Lock-step over loopback reproduces the offline compiled loop bit for bit.

The box runs in a thread of the test process here (same kernels, no start-up cost); the
CLI test further down runs it as ``tumourmimic twin serve`` in its own process.
"""

from __future__ import annotations

import contextlib
import threading

import numpy as np
import pytest

from tumourmimic.control.cascaded import CascadedController
from tumourmimic.control.identification import nominal_valve_map
from tumourmimic.control.parameters import load_controller_params
from tumourmimic.control.pid import PIDController
from tumourmimic.control.tuning import default_motion_flag
from tumourmimic.experiment.closed_loop import ClosedLoop
from tumourmimic.realtime.box import IOBox, SimulatedPlant, open_socket
from tumourmimic.realtime.loop import RemoteLoop
from tumourmimic.rig import kinematics, load_rig
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch
from tumourmimic.twin.faults import parse_fault

NOMINAL = load_rig()
TRUE = apply_mismatch(NOMINAL, ParameterMismatch(), 3)


@contextlib.contextmanager
def box_thread(plant: SimulatedPlant, **kw):
    sock = open_socket("127.0.0.1", 0)
    box = IOBox(plant, sock, log=lambda _text: None, **kw)
    stop = threading.Event()
    thread = threading.Thread(target=box.serve, kwargs={"until": stop.is_set}, daemon=True)
    thread.start()
    try:
        yield f"udp://127.0.0.1:{sock.getsockname()[1]}", box
    finally:
        stop.set()
        thread.join(5)
        sock.close()


def _flag(duration_s: float) -> np.ndarray:
    t = np.arange(round(duration_s / 1e-3)) * 1e-3
    return kinematics.cylinder_flag_from_end_effector(default_motion_flag(t), NOMINAL.geometry)


def _controller(kind: str):
    if kind == "pid":
        return PIDController(NOMINAL, load_controller_params())
    return CascadedController(NOMINAL, nominal_valve_map(NOMINAL), load_controller_params())


FIELDS = ("x_ref", "x_true", "x_meas", "r_true", "p_true", "p_meas", "p_des", "u", "f_u_hat",
          "diag", "v_true")


@pytest.mark.parametrize("kind", ["cascaded", "pid"])
def test_lockstep_loop_equals_the_offline_loop_bit_for_bit(kind):
    flag = _flag(1.2)
    offline = ClosedLoop(TRUE, _controller(kind), seed=3, nominal=NOMINAL, supervise=True)
    offline.restart()
    want = [offline.run(flag[:, :500]), offline.run(flag[:, 500:])]
    plant = SimulatedPlant(TRUE, seed=3)
    with box_thread(plant, lockstep=True) as (url, _box):
        remote = RemoteLoop(url, _controller(kind), nominal=NOMINAL, supervise=True)
        try:
            remote.restart()
            got = [remote.run(flag[:, :500]), remote.run(flag[:, 500:])]
            report = remote.report()
        finally:
            remote.close()
    for g, w in zip(got, want, strict=True):
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(g, name), getattr(w, name), err_msg=name)
        assert g.tripped_at is None and w.tripped_at is None
    assert remote.time_s == offline.time_s
    assert report["cycles"] == flag.shape[1] and report["mode"] == "lock-step"
    assert report["malformed_frames"] == 0 and report["round_trip_us"]["p50"] > 0


def test_lockstep_trip_and_safe_state_hold_equal_the_offline_loop():
    # a dropped-out pressure sensor at 0.3 s: the supervisor trips in both, holds the
    # safe state for the hold time, and both end at the same sample
    flag = _flag(1.5)
    faults = (parse_fault("pressure-dropout:2A@0.3"),)
    offline = ClosedLoop(TRUE, _controller("cascaded"), seed=1, nominal=NOMINAL,
                         supervise=True, faults=faults, hold_s=0.2)
    offline.restart()
    want = offline.run(flag)
    plant = SimulatedPlant(TRUE, seed=1, faults=faults)
    with box_thread(plant, lockstep=True) as (url, _box):
        remote = RemoteLoop(url, _controller("cascaded"), nominal=NOMINAL, hold_s=0.2)
        try:
            remote.restart()
            got = remote.run(flag)
        finally:
            remote.close()
    assert want.tripped_at is not None and got.tripped_at == want.tripped_at
    assert len(got.t_s) == len(want.t_s) < flag.shape[1]
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    assert remote.trip_report() == offline.trip_report()
    assert remote.hold_done and offline.hold_done


def test_a_box_without_an_answer_is_a_clear_error():
    from tumourmimic.realtime.loop import IOError_

    sock = open_socket("127.0.0.1", 0)  # bound, but nobody answers
    try:
        with pytest.raises(IOError_, match="no answer"):
            RemoteLoop(f"udp://127.0.0.1:{sock.getsockname()[1]}", _controller("pid"),
                       nominal=NOMINAL, connect_timeout_s=0.3)
    finally:
        sock.close()


def test_lockstep_chunks_and_an_estop_equal_the_offline_loop():
    flag = _flag(1.0)
    calls = {"offline": [], "remote": []}

    def hook(name):
        def on_chunk(k0, k1, arrays):
            calls[name].append((k0, k1, arrays["u"][k0:k1].copy(), arrays["x_true"][k0:k1].copy()))
            return len(calls[name]) == 3  # e-stop after the third chunk
        return on_chunk

    offline = ClosedLoop(TRUE, _controller("pid"), seed=2, nominal=NOMINAL, supervise=True,
                         hold_s=0.1)
    offline.restart()
    want = offline.run(flag, chunk_samples=150, on_chunk=hook("offline"))
    plant = SimulatedPlant(TRUE, seed=2)
    with box_thread(plant, lockstep=True) as (url, _box):
        remote = RemoteLoop(url, _controller("pid"), nominal=NOMINAL, hold_s=0.1)
        try:
            remote.restart()
            got = remote.run(flag, chunk_samples=150, on_chunk=hook("remote"))
        finally:
            remote.close()
    assert want.tripped_at == got.tripped_at == 450
    assert remote.trip_report()["name"] == offline.trip_report()["name"] == "operator-stop"
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    assert [c[:2] for c in calls["remote"]] == [c[:2] for c in calls["offline"]]
    for a, b in zip(calls["remote"], calls["offline"], strict=True):
        np.testing.assert_array_equal(a[2], b[2])
        np.testing.assert_array_equal(a[3], b[3])
