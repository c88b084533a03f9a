"""The chunked closed loop and the between-chunk hook of a run: chunking changes no number;
the hook sees every sample, and its stop / e-stop requests end the run as documented."""

from __future__ import annotations

import numpy as np
import pytest

from tumourmimic.control.cascaded import CascadedController
from tumourmimic.control.tuning import default_motion_flag
from tumourmimic.experiment.closed_loop import ClosedLoop, identify_on_twin
from tumourmimic.experiment.hooks import ESTOP, STOP, Chunk
from tumourmimic.experiment.runner import RunSettings, run_experiment
from tumourmimic.motion import SeppenwooldeModel
from tumourmimic.rig import load_rig
from tumourmimic.rig.kinematics import cylinder_flag_from_end_effector
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch
from tumourmimic.twin.faults import parse_fault

NOMINAL = load_rig()
TRUE = apply_mismatch(NOMINAL, ParameterMismatch(), seed=0)
FIELDS = ("x_true", "x_meas", "p_true", "p_meas", "u", "diag", "x_ref", "f_u_hat", "v_true")


@pytest.fixture(scope="module")
def vmap():
    return identify_on_twin(TRUE, NOMINAL, seed=0).valve_map


def _flag(duration_s: float) -> np.ndarray:
    t = np.arange(round(duration_s * 1000)) * 1e-3
    return cylinder_flag_from_end_effector(default_motion_flag(t), NOMINAL.geometry)


def _loop(vmap, faults=()):
    loop = ClosedLoop(TRUE, CascadedController(NOMINAL, vmap), seed=4, nominal=NOMINAL,
                      supervise=True, faults=faults)
    return loop


@pytest.mark.parametrize("fault", [None, "valve-stuck:3A@0.7"])
def test_chunked_loop_is_bit_identical(vmap, fault):
    """Chunks of 7 and 100 samples give the very numbers of one call, across a trip and
    a safe-state hold that spans two calls."""
    faults = (parse_fault(fault),) if fault else ()
    flag = _flag(1.0)
    results = []
    for chunk in (None, 7, 100):
        loop = _loop(vmap, faults)
        seen: list[tuple[int, int]] = []

        def hook(k0, k1, arrays, seen=seen):
            seen.append((k0, k1))
            return False

        hook = hook if chunk else None
        first = loop.run(flag, chunk_samples=chunk, on_chunk=hook)
        second = loop.run(flag[:, -300:], chunk_samples=chunk, on_chunk=hook)
        results.append((first, second, loop.time_s, loop.trip_report()))
        if chunk:
            # the chunks tile the samples done, in order
            starts = [k0 for k0, _ in seen if k0 == 0]
            assert len(starts) == (2 if len(second.t_s) else 1)
    ref = results[0]
    if fault:
        assert ref[0].tripped_at is not None and ref[3]["name"] != "operator-stop"
    for other in results[1:]:
        for a, b in zip(ref[:2], other[:2], strict=True):
            assert a.tripped_at == b.tripped_at
            for name in FIELDS:
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), name)
        assert other[2] == ref[2] and other[3] == ref[3]


def test_estop_latches_the_safe_state_at_the_chunk_boundary(vmap):
    loop = _loop(vmap)
    flag = _flag(2.0)
    res = loop.run(flag, chunk_samples=50, on_chunk=lambda k0, k1, a: k1 >= 300)
    assert res.tripped_at == 300
    assert loop.trip_report()["name"] == "operator-stop"
    assert len(res.t_s) == 300 + 500  # the 0.5 s hold, then the run returns
    assert np.all(res.u[300:] == 0.0)  # all valves closed
    np.testing.assert_array_equal(res.x_ref[300:], np.repeat(flag[0, 300:301], 500, axis=0))


def _settings(vmap, **kw):
    return RunSettings(controller="cascaded", ilc="heuristic", trials=3, valve_map=vmap, **kw)


def _run(vmap, hook=None, chunk_s=0.1, **kw):
    return run_experiment(SeppenwooldeModel(), NOMINAL, _settings(vmap, **kw),
                          on_chunk=hook, chunk_s=chunk_s)


def _series_equal(a, b):
    assert len(a.trials) == len(b.trials)
    for ta, tb in zip(a.trials, b.trials, strict=True):
        assert ta.metrics.as_dict() == tb.metrics.as_dict()
        for k in ta.series:
            np.testing.assert_array_equal(ta.series[k], tb.series[k], k)
    for ua, ub in zip(a.unscored, b.unscored, strict=True):
        for k in ua:
            np.testing.assert_array_equal(ua[k], ub[k], k)


def test_chunked_run_is_bit_identical_and_the_hook_sees_every_sample(vmap):
    plain = _run(vmap)
    chunks: list[Chunk] = []
    hooked = _run(vmap, hook=chunks.append, chunk_s=0.037)
    _series_equal(plain, hooked)
    assert plain.summary()["trials"] == hooked.summary()["trials"]
    t = np.concatenate([c.t_s for c in chunks])
    recorded = np.concatenate([plain.unscored[0]["t"]] + [tr.series["t"] for tr in plain.trials]
                              + [plain.unscored[1]["t"]])
    np.testing.assert_array_equal(t, recorded)
    assert {c.piece for c in chunks} == {"lead-in", "trial", "lead-out"}
    assert [c.trial for c in chunks if c.piece == "trial"][-1] == 3
    # the chunk data are the recorded ones
    trial2 = [c for c in chunks if c.trial == 2]
    np.testing.assert_array_equal(np.concatenate([c.u for c in trial2]),
                                  plain.trials[1].series["u"])
    np.testing.assert_array_equal(np.concatenate([c.r_true for c in trial2]),
                                  plain.trials[1].series["r_true"])
    np.testing.assert_array_equal(np.concatenate([c.r_ref for c in trial2]),
                                  plain.trials[1].series["r_ref"])
    assert plain.complete and plain.summary()["stopped"] is None


def test_stop_finishes_the_trial_and_brings_the_rig_to_rest(vmap):
    def hook(chunk: Chunk):
        return STOP if chunk.trial == 2 and chunk.t_s[0] > 9.0 else None

    res = _run(vmap, hook=hook)
    assert [t.trial for t in res.trials] == [1, 2]
    assert res.interrupted is None and res.trip is None and not res.ended_by_fault
    assert res.stop["action"] == STOP and res.stop["trials_done"] == 1
    assert len(res.unscored) == 2  # lead-in and the lead-out to rest
    assert not res.complete
    # the lead-out ends at rest at home
    end = res.unscored[1]
    assert np.max(np.abs(end["r_ref"][-1])) < 1e-9


def test_estop_cuts_the_trial_marks_it_and_holds_the_safe_state(vmap):
    def hook(chunk: Chunk):
        return ESTOP if chunk.t_s[-1] >= 9.4 else None

    res = _run(vmap, hook=hook)
    assert [t.trial for t in res.trials] == [1]
    assert not res.ended_by_fault and res.trip is None
    assert res.interrupted["piece"] == "trial" and res.interrupted["trial"] == 2
    assert res.interrupted["complete"] is False
    series = res.interrupted["series"]
    k = int(np.argmax(series["t"] >= res.stop["t_s"] - 1e-9))
    assert np.all(series["u"][k:] == 0.0)
    assert series["t"][-1] - res.stop["t_s"] == pytest.approx(0.499, abs=1.5e-3)
    s = res.summary()
    assert s["complete"] is False and s["stopped"]["action"] == ESTOP
    assert s["stopped"]["safe_state"] == "valves closed"
