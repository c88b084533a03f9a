"""The packed-array layouts: names, prefixes and sizes agree, and every packer fills every slot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tumourmimic._layout import Slots, block_names
from tumourmimic.control import _kernels as ck
from tumourmimic.control import supervisor as sv
from tumourmimic.control.cascaded import pack_cascaded_params
from tumourmimic.control.parameters import load_controller_params
from tumourmimic.control.pid import pack_pid_params
from tumourmimic.rig import _kinematics_kernels as kk
from tumourmimic.rig import load_rig
from tumourmimic.rig.ports import N_SENSORS
from tumourmimic.twin import _kernels as tk
from tumourmimic.twin import faults as fl

KERNEL_MODULES = (kk, tk, fl, ck, sv)


def _blocks():
    return [(m, v) for m in KERNEL_MODULES for v in vars(m).values() if isinstance(v, Slots)]


def test_every_kernel_module_declares_its_layouts_with_slots():
    assert {m for m, _ in _blocks()} == set(KERNEL_MODULES)


def test_each_block_has_its_own_prefix():
    prefixes = [b.prefix for _, b in _blocks()]
    assert len(prefixes) == len(set(prefixes)), prefixes
    # no prefix is the start of another one, so a name belongs to one block only
    for p in prefixes:
        assert not [q for q in prefixes if q != p and q.startswith(p)], p


@pytest.mark.parametrize(("module", "block"), _blocks(),
                         ids=lambda x: getattr(x, "prefix", getattr(x, "__name__", "")))
def test_names_of_a_block_are_its_slots_in_order(module, block):
    names = block_names(vars(module), block)
    starts = [int(s) for s in np.cumsum([0, *block.widths[:-1]])]
    assert sorted(names.values()) == starts, names


def test_state_columns_of_the_twin_follow_their_names():
    assert [getattr(tk, n) for n in tk.STATE_NAMES] == list(range(tk.NSTATE))


@pytest.fixture(scope="module")
def rig():
    return load_rig()


def test_twin_packer_fills_every_slot(rig):
    assert np.isfinite(tk.pack_params(rig)).all()


@pytest.mark.parametrize("options", [
    {},
    {"encoder_observer": "cell", "friction_observer": "off"},
    {"friction_observer": "lugre", "encoder_observer": "linear"},
    {"friction_observer": "off", "encoder_observer": "linear"},
])
def test_cascaded_packer_fills_every_slot(rig, options):
    settings = load_controller_params()
    if options:
        settings = settings.with_cascaded(**options)
    p = pack_cascaded_params(rig, settings)
    assert p.shape == (ck.NPARAM,)
    assert np.isfinite(p).all(), np.flatnonzero(~np.isfinite(p))


def test_cascaded_reset_fills_every_state_slot(rig):
    settings = load_controller_params().with_cascaded(encoder_observer="cell",
                                                      friction_observer="off")
    p = pack_cascaded_params(rig, settings)
    state = np.full(ck.NSTATE, np.nan)
    sensors = np.zeros(N_SENSORS)
    sensors[3:] = 2.0e5
    ck.cascaded_reset(state, p, np.zeros(1), sensors)
    assert np.isfinite(state).all(), np.flatnonzero(~np.isfinite(state))


def test_pid_packer_and_reset_fill_every_slot(rig):
    p = pack_pid_params(rig, load_controller_params())
    assert p.shape == (ck.PID_NPARAM,)
    assert np.isfinite(p).all()
    state = np.full(ck.PID_NSTATE, np.nan)
    ck.pid_reset(state, p, np.zeros(1), np.zeros(N_SENSORS))
    assert np.isfinite(state).all()


def test_supervisor_packer_fills_every_slot(rig):
    p = sv.pack_supervisor_params(rig, 1e-3)
    assert p.shape == (sv.NSPARAM,)
    assert np.isfinite(p).all()


def test_fault_table_fills_every_column_but_the_held_reading():
    faults = [fl.parse_fault(t).at(1.0) for t in
              ("pressure-dropout", "pressure-freeze:1B", "encoder-skip:beta", "supply-loss",
               "valve-stuck:2A")]
    table = fl.pack_faults(faults)
    assert table.shape == (len(faults), fl.NFAULT)
    held = np.zeros(fl.NFAULT, dtype=bool)
    held[fl.F_HELD] = True
    assert np.isfinite(table[:, ~held]).all()
    assert all(math.isnan(v) for v in table[:, fl.F_HELD])
