"""Atomic output files: write a temporary file beside the target, then rename it."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from tumourmimic.errors import ResultsFileError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path in the target's directory; rename it onto ``path`` on success.

    ``os.replace`` within one directory is atomic, so readers see either the old file or
    the complete new one, and a failure (exception, full disk) leaves no partial file:
    the temporary file is removed and the exception propagates. The temporary name keeps
    the target's suffix so that writers choosing a format by extension still work.

    Raises
    ------
    ResultsFileError
        If the directory does not exist or cannot be written.
    """
    target = Path(path)
    directory = target.parent if str(target.parent) else Path(".")
    if not directory.is_dir():
        raise ResultsFileError(f"the directory {directory} does not exist", source=str(target))
    try:
        fd, tmp_name = tempfile.mkstemp(
            prefix=f".{target.name}.", suffix=f".tmp{target.suffix}", dir=directory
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
