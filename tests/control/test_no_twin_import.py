"""The architecture rule: nothing under control/ imports twin/ (docs/ARCHITECTURE.md)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import tumourmimic.control

CONTROL_DIR = Path(tumourmimic.control.__file__).parent


def _imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative import inside the control package
                base = "tumourmimic.control"
                names.add(f"{base}.{node.module}" if node.module else base)
            elif node.module:
                names.add(node.module)
                names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def test_no_control_source_names_twin():
    sources = sorted(CONTROL_DIR.rglob("*.py"))
    assert sources, "control package has no sources?"
    offenders = {
        str(p.relative_to(CONTROL_DIR)): sorted(m for m in _imported_modules(p)
                                                if m.startswith("tumourmimic.twin"))
        for p in sources
    }
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, f"control/ imports twin/: {offenders}"
    for p in sources:
        assert "tumourmimic.twin" not in p.read_text(encoding="utf-8").replace(
            "never imports tumourmimic.twin", ""), p


def test_importing_every_control_module_leaves_twin_unloaded():
    modules = sorted(p.stem for p in CONTROL_DIR.glob("*.py") if p.stem != "__init__")
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}:\n"
        "    importlib.import_module('tumourmimic.control.' + m)\n"
        "loaded = sorted(k for k in sys.modules if k.startswith('tumourmimic.twin'))\n"
        "print(','.join(loaded))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "", f"importing control/ loaded {out.stdout.strip()}"
