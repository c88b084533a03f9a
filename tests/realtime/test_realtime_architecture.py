"""The I/O box is plant side only; the remote loop is controller side only."""

from __future__ import annotations

import ast
from pathlib import Path

import tumourmimic

REALTIME = Path(tumourmimic.__file__).parent / "realtime"


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
    return names


def test_the_box_never_imports_the_controller():
    bad = {m for m in _imports(REALTIME / "box.py")
           if m.startswith(("tumourmimic.control", "tumourmimic.learning",
                            "tumourmimic.experiment", "tumourmimic.realtime.loop"))}
    assert not bad


def test_the_remote_loop_never_imports_the_twin():
    for name in ("loop.py", "identify.py", "worker.py", "handshake.py"):
        bad = {m for m in _imports(REALTIME / name)
               if m.startswith(("tumourmimic.twin", "tumourmimic.realtime.box"))}
        assert not bad, name
