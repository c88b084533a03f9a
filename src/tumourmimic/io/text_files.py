"""Reading a user's text file (a TOML settings file, a valve map) with a clear error, and
the text of a file shipped with the package."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from tumourmimic.errors import TumourMimicError


def read_user_text(path: str | Path, error: type[TumourMimicError]) -> str:
    """The UTF-8 text of ``path``; a missing or unreadable file raises ``error`` naming it."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error("file not found", source=str(path)) from None
    except IsADirectoryError:
        raise error("is a directory, not a file", source=str(path)) from None
    except (OSError, UnicodeDecodeError) as err:
        raise error(f"cannot read the file: {err}", source=str(path)) from None


def shipped_text(name: str) -> str:
    """The text of ``name`` in the package's ``data`` folder (the default rig, a profile)."""
    return resources.files("tumourmimic").joinpath("data", name).read_text(encoding="utf-8")
