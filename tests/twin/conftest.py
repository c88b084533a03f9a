"""Shared fixtures of the twin tests: the default rig and edited variants of it."""

from __future__ import annotations

import pytest
from twin_helpers import no_gravity

from tumourmimic.rig import RigParams, load_rig


@pytest.fixture(scope="session")
def rig() -> RigParams:
    return load_rig()


@pytest.fixture(scope="session")
def rig_flat(rig: RigParams) -> RigParams:
    """The default rig without gravity on the payload."""
    return no_gravity(rig)
