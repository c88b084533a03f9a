"""Shared fixtures: the nominal rig, a mismatched true rig and a valve map identified on it."""

from __future__ import annotations

import pytest

from tumourmimic.experiment.closed_loop import identify_on_twin
from tumourmimic.rig import load_rig
from tumourmimic.rig.mismatch import ParameterMismatch, apply_mismatch


@pytest.fixture(scope="session")
def nominal():
    return load_rig()


@pytest.fixture(scope="session")
def true_rig(nominal):
    return apply_mismatch(nominal, ParameterMismatch(), seed=0)


@pytest.fixture(scope="session")
def identified(nominal, true_rig):
    """Blocked-piston identification on the mismatched twin, sensor noise on."""
    return identify_on_twin(true_rig, nominal, seed=7)
