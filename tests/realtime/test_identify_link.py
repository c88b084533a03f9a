"""The valve identification over the I/O link: the offline experiment as command frames.

In lock-step over loopback it draws the same noise and integrates the same way as the
offline identification on the twin of the same seed, so the identified maps are equal.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from test_lockstep import box_thread

from tumourmimic.control.identification import IdentificationSettings
from tumourmimic.errors import TumourMimicError
from tumourmimic.experiment.closed_loop import identify_on_twin
from tumourmimic.realtime import protocol as pr
from tumourmimic.realtime.box import SimulatedPlant
from tumourmimic.realtime.identify import LinkPlant, identify_over_link
from tumourmimic.rig import load_rig
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch

NOMINAL = load_rig()
#: A shorter experiment than the shipped one (fewer test inputs, shorter sweeps): the
#: equality does not depend on the grid, and a sample over the link costs a round trip.
SHORT = IdentificationSettings(inputs=(0.1, 1.0), precondition_s=0.1,
                               max_sweep_s=0.25)


def test_lockstep_identification_over_the_link_equals_the_offline_one():
    true_rig = apply_mismatch(NOMINAL, ParameterMismatch(), 0)
    t0 = time.perf_counter()
    offline = identify_on_twin(true_rig, NOMINAL, seed=0, settings=SHORT)
    t1 = time.perf_counter()
    with box_thread(SimulatedPlant(true_rig, seed=0), lockstep=True) as (url, box):
        remote = identify_over_link(url, NOMINAL, error=TumourMimicError, settings=SHORT)
    t2 = time.perf_counter()
    print(f"identification offline {t1 - t0:.1f} s, over the link (lock-step) {t2 - t1:.1f} s")
    assert box.stats["sessions"] == 1 and box.stats["malformed"] == 0
    a, b = remote.valve_map, offline.valve_map
    np.testing.assert_array_equal(a.u_grid, b.u_grid)
    np.testing.assert_array_equal(a.p_grid_pa, b.p_grid_pa)
    np.testing.assert_array_equal(a.flow_kg_s, b.flow_kg_s)
    np.testing.assert_array_equal(remote.b, offline.b)
    assert [s.t_s.size for s in remote.sweeps] == [s.t_s.size for s in offline.sweeps]
    assert remote.valve_map.info["plant"].startswith(f"I/O box {url}")


def test_the_link_plant_holds_the_pistons_and_refuses_a_wrong_rate():
    true_rig = apply_mismatch(NOMINAL, ParameterMismatch(), 1)
    with box_thread(SimulatedPlant(true_rig, seed=1), lockstep=True) as (url, _box):
        plant = LinkPlant(url, dt_s=1e-3, error=TumourMimicError)
        try:
            assert plant.ack.capabilities & pr.CAP_HOLD_PISTONS
            s0 = plant.reset()
            plant.hold_pistons(True)
            u = np.full(6, 1.0)  # every chamber filled: the pistons would move if free
            for _ in range(200):
                s = plant.advance(u, 1e-3)
            assert plant._frame.status & pr.ST_PISTONS_HELD
            np.testing.assert_array_equal(s[:2], s0[:2])  # encoders: not a count moved
            assert np.all(s[3:] > s0[3:])  # the chambers filled
            plant.hold_pistons(False)
            s = plant.advance(np.zeros(6), 1e-3)
            assert not plant._frame.status & pr.ST_PISTONS_HELD
            with pytest.raises(TumourMimicError, match="advances 1 ms per sample"):
                plant.advance(u, 2e-3)
        finally:
            plant.close()
        with pytest.raises(TumourMimicError, match="samples at 1000 Hz"):
            LinkPlant(url, dt_s=2e-3, error=TumourMimicError)
