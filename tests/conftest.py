"""Fixtures shared by every test package: the shared trace folder and a CLI runner."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest
from click.testing import CliRunner

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"


@pytest.fixture
def shared_data() -> Path:
    """``<repo>/../shared/data``; skips the test when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared trace folder {SHARED_DATA} is absent")
    return SHARED_DATA


@pytest.fixture
def cli_runner() -> CliRunner:
    """A runner that keeps stderr apart from stdout (click 8.1 needs mix_stderr=False)."""
    if "mix_stderr" in inspect.signature(CliRunner).parameters:
        return CliRunner(mix_stderr=False)  # type: ignore[call-arg]
    return CliRunner()
