"""The rules that carry the architecture, on the import statements of the sources.

control/ and learning/ never import twin/; twin/ never imports control/ or learning/. Only
experiment/ wires them together. Over the network the same split holds: the I/O box
(realtime/box.py) is plant side only, the remote loop controller side only.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

import tumourmimic

PACKAGE = Path(tumourmimic.__file__).parent
FORBIDDEN = {
    "control": ("tumourmimic.twin", "tumourmimic.experiment"),
    "learning": ("tumourmimic.twin", "tumourmimic.experiment", "tumourmimic.control"),
    "twin": ("tumourmimic.control", "tumourmimic.learning", "tumourmimic.experiment"),
    "offline": ("tumourmimic.twin",),
}


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_sources_do_not_import_the_forbidden_packages(package):
    sources = sorted((PACKAGE / package).rglob("*.py"))
    assert sources
    bad = {str(p.name): sorted(m for m in _imports(p) if m.startswith(FORBIDDEN[package]))
           for p in sources}
    assert not {k: v for k, v in bad.items() if v}


def test_the_box_never_imports_the_controller():
    bad = {m for m in _imports(PACKAGE / "realtime" / "box.py")
           if m.startswith(("tumourmimic.control", "tumourmimic.learning",
                            "tumourmimic.experiment", "tumourmimic.realtime.loop"))}
    assert not bad


def test_the_remote_loop_never_imports_the_twin():
    for name in ("loop.py", "identify.py", "worker.py", "handshake.py"):
        bad = {m for m in _imports(PACKAGE / "realtime" / name)
               if m.startswith(("tumourmimic.twin", "tumourmimic.realtime.box"))}
        assert not bad, name


@pytest.mark.parametrize("package", ["control", "learning"])
def test_importing_the_package_loads_no_twin(package):
    modules = sorted(p.stem for p in (PACKAGE / package).glob("*.py") if p.stem != "__init__")
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}:\n"
        f"    importlib.import_module('tumourmimic.{package}.' + m)\n"
        "print(','.join(sorted(k for k in sys.modules if k.startswith('tumourmimic.twin'))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == ""


#: A command line quoted in a message ('tumourmimic run --out DIR'): guidance about another
#: command, not a flag of the one that failed.
_QUOTED_COMMAND = re.compile(r"'tumourmimic [^']*'|`tumourmimic [^`]*`")
_FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")


def _raised_texts(path: Path):
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Raise) and node.exc is not None:
            parts = [n.value for n in ast.walk(node.exc)
                     if isinstance(n, ast.Constant) and isinstance(n.value, str)]
            yield node.lineno, "".join(parts)


def test_library_errors_name_parameters_not_flags():
    # The library names its parameter (source="io_url", or `allow_late_faults` in the text);
    # the CLI turns it into the option the user typed (cli.error_line.renamed_for_user).
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.relative_to(PACKAGE).parts[0] in ("cli", "console"):
            continue
        for line, text in _raised_texts(path):
            flags = _FLAG.findall(_QUOTED_COMMAND.sub("", text))
            if flags:
                found.append(f"{path.relative_to(PACKAGE)}:{line}: {flags}")
    assert not found, "\n".join(found)
