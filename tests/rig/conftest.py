"""Shared fixtures of the rig tests: the default rig and a way to write edited copies."""

from __future__ import annotations

import re
from collections.abc import Callable
from importlib import resources
from pathlib import Path

import pytest

from tumourmimic.rig import RigParams, load_rig


@pytest.fixture(scope="session")
def rig() -> RigParams:
    return load_rig()


@pytest.fixture(scope="session")
def default_text() -> str:
    return resources.files("tumourmimic").joinpath("data", "default_rig.toml").read_text()


def edit_toml(text: str, key: str, value: str | None) -> str:
    """Replace the single line ``key = ...`` by ``key = value`` (or delete it if None)."""
    pattern = re.compile(rf"^{re.escape(key)} = .*$", re.MULTILINE)
    assert len(pattern.findall(text)) == 1, f"key {key} is not unique in the rig file"
    return pattern.sub("" if value is None else f"{key} = {value}", text)


@pytest.fixture
def rig_file(tmp_path: Path, default_text: str) -> Callable[..., Path]:
    """Write the default rig with some keys replaced: ``rig_file(stroke_mm="30.0")``."""

    def write(extra: str = "", **changes: str | None) -> Path:
        text = default_text
        for key, value in changes.items():
            text = edit_toml(text, key, value)
        path = tmp_path / "rig.toml"
        path.write_text(text + extra, encoding="utf-8")
        return path

    return write
