"""Atomic file writes: a temporary file in the target's directory, then a rename.

An interrupted write (an exception, Ctrl-C) leaves either the previous file or a complete
new one, never a truncated file: ``os.replace`` is atomic on POSIX and Windows when source
and target are on the same file system, which a sibling temporary file guarantees.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from tumourmimic.errors import ResultsFileError


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``target``; rename it onto ``target`` on success.

    The caller writes the whole file to the yielded path (with any library: h5py,
    matplotlib, numpy). On any exception, including KeyboardInterrupt, the temporary file
    is removed and ``target`` is left as it was.

    Raises
    ------
    ResultsFileError
        The target's directory does not exist or is not writable.
    """
    target = Path(target)
    directory = target.parent if str(target.parent) else Path(".")
    if not directory.is_dir():
        raise ResultsFileError("directory does not exist", source=str(directory))
    try:
        fd, tmp_name = tempfile.mkstemp(
            prefix=f".{target.name}.", suffix=".tmp" + target.suffix, dir=directory
        )
    except OSError as err:
        raise ResultsFileError(f"cannot write here: {err.strerror}", source=str(target)) from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        # mkstemp creates the file 0600; give the result the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_text_atomic(target: str | Path, text: str) -> None:
    """Write ``text`` to ``target`` atomically (UTF-8)."""
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")
