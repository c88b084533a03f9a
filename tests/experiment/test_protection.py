"""Protection: no reference outside the strokes or beyond the speed limits reaches the
controller, whatever the ILC correction; the ILC correction is bounded."""

from __future__ import annotations

import numpy as np

from tumourmimic.experiment.closed_loop import identify_on_twin
from tumourmimic.experiment.runner import (
    ILC_MAX_ABS_M,
    RunSettings,
    _bounded_guard,
    guard_reference,
    reference_limits,
    run_experiment,
)
from tumourmimic.learning.guard import GuardSettings
from tumourmimic.motion import SeppenwooldeModel
from tumourmimic.rig import load_rig
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch


def test_guard_clips_positions_and_speeds():
    rig = load_rig()
    lim = reference_limits(rig)
    n = 100
    flag = np.zeros((4, n, 3))
    flag[0] = 0.025
    flag[0, 50:, 0] = 0.2          # far beyond the stroke
    flag[0, 10:20, 1] = -0.01      # behind the A-side stop
    flag[1, 30:40, 2] = 5.0        # 5 m/s
    out, events = guard_reference(flag, rig)
    assert np.all(out[0] >= lim["lo"]) and np.all(out[0] <= lim["hi"])
    assert np.all(np.abs(out[1]) <= lim["v_max"])
    kinds = {(e["cylinder"], e["kind"]) for e in events}
    assert kinds == {(1, "position clipped"), (2, "position clipped"), (3, "speed clipped")}
    _, none = guard_reference(np.full((4, 5, 3), 0.025) * [[[1]], [[0]], [[0]], [[0]]], rig)
    assert none == []


def test_ilc_bounds_always_set():
    g = _bounded_guard(GuardSettings(max_abs_m=None, max_rate_m_s=None))
    assert g.max_abs_m == ILC_MAX_ABS_M and g.max_rate_m_s is not None
    assert _bounded_guard(GuardSettings(max_abs_m=1.0)).max_abs_m == ILC_MAX_ABS_M


def test_pathological_correction_never_leaves_the_strokes():
    nominal = load_rig()
    true_rig = apply_mismatch(nominal, ParameterMismatch(), 0)
    vmap = identify_on_twin(true_rig, nominal, seed=0).valve_map
    n = 4000
    bad = np.zeros((4, n, 3))
    bad[0] = 0.04 * np.sin(2 * np.pi * np.arange(n) / n)[:, None]   # +-40 mm
    bad[1] = 0.04 * 2 * np.pi / 4.0 * np.cos(2 * np.pi * np.arange(n) / n)[:, None]
    settings = RunSettings(trials=1, ilc="heuristic", valve_map=vmap, learned_flag=bad)
    res = run_experiment(SeppenwooldeModel(), nominal, settings)
    lim = reference_limits(nominal)
    pieces = [*res.unscored, *(t.series for t in res.trials)]
    if res.interrupted is not None:
        pieces.append(res.interrupted["series"])
    for p in pieces:
        assert np.all(p["x_d"] >= lim["lo"] - 1e-12) and np.all(p["x_d"] <= lim["hi"] + 1e-12)
    assert res.guard_events and res.summary()["reference_guard"]
