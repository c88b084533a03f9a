"""Atomic file writes: a temporary file in the target's directory, then a rename.

An interrupted write (an exception, Ctrl-C) leaves either the previous file or a complete
new one, never a truncated file: ``os.replace`` is atomic on POSIX and Windows when source
and target are on the same file system, which a sibling temporary file guarantees.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import shutil
import sys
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


# ---------------------------------------------------------------------------------------
# Output files and folders as one unit

#: Set while a folder swap is under way; the CLI's signal handler waits for it to end.
_swapping = 0


def swap_in_progress() -> bool:
    """True while :func:`atomic_directory` is renaming folders (never interrupt that)."""
    return _swapping > 0


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False if unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                          ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def check_output_path(target: str | Path, option: str, *, force: bool = False,
                      directory: bool = False, inputs: tuple[str | Path, ...] = ()) -> Path:
    """Refuse an output path before any work is done; the path.

    Refused: an empty name; a path whose parent exists but is not a writable directory;
    a file where a folder is wanted (and the other way round); an existing target
    without ``force``; a target that is one of ``inputs`` (never overwrite what is read),
    even with ``force``. Missing parent folders are created when the output is written.

    Raises
    ------
    ResultsFileError
        Naming ``option`` and the path.
    """
    text = os.fspath(target)
    if not text.strip():
        raise ResultsFileError("an empty path is not a place to write to", source=option)
    path = Path(text)
    what = "folder" if directory else "file"
    for given in inputs:
        if _same_file(path, Path(given)):
            raise ResultsFileError(f"{text!r} is also an input of this command; refusing to "
                                   "overwrite it", source=option)
    if path.exists() or path.is_symlink():
        if directory and not path.is_dir():
            raise ResultsFileError(f"{text!r} exists and is not a folder", source=option)
        if not directory and path.is_dir():
            raise ResultsFileError(f"{text!r} is a folder, not a file", source=option)
        if not force:
            raise ResultsFileError(f"{text!r} exists; pass `force` to replace the {what} "
                                   "as a whole", source=option)
    ancestor = path.parent if str(path.parent) else Path(".")
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ResultsFileError(f"{str(ancestor)!r} is not a folder", source=option)
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ResultsFileError(f"cannot write into {str(ancestor)!r} (permission denied)",
                               source=option)
    return path


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _make_parents(directory: Path) -> list[Path]:
    # the folders created, deepest first, so that a failed write can remove them again
    made: list[Path] = []
    d = directory
    while not d.exists():
        made.append(d)
        d = d.parent
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ResultsFileError(f"cannot create the folder: {err.strerror}",
                               source=str(directory)) from None
    return made


def _remove_empty(folders: list[Path]) -> None:
    for d in folders:
        with contextlib.suppress(OSError):
            d.rmdir()


@contextlib.contextmanager
def atomic_directory(target: str | Path, *, force: bool = False) -> Iterator[Path]:
    """Yield a temporary sibling folder of ``target``; put it in place of ``target`` at the end.

    The caller writes every file of the result into the yielded folder. On success the
    folder becomes ``target`` in one step; with ``force`` an existing ``target`` is
    replaced as a whole (no file of it stays beside the new ones). On any exception,
    KeyboardInterrupt included, the temporary folder is deleted and ``target`` is left as
    it was; so at every moment ``target`` is the complete old folder or the complete new
    one. On Linux the swap is one ``renameat2(RENAME_EXCHANGE)`` call; elsewhere (or on
    a file system without it) it is two renames, old aside then new in, and for the
    microseconds between them ``target`` does not exist (never a mix of the two).
    Missing parent folders are created (and removed again if the write fails).

    Raises
    ------
    ResultsFileError
        ``target`` exists and ``force`` is not set, is not a folder, or cannot be written.
    """
    global _swapping
    target = Path(target)
    if not str(target).strip():
        raise ResultsFileError("an empty path is not a place to write to", source="''")
    if target.exists() and not target.is_dir():
        raise ResultsFileError("exists and is not a folder", source=str(target))
    if target.exists() and not force:
        raise ResultsFileError("exists; pass `force` to replace the folder as a whole",
                               source=str(target))
    parent = target.parent if str(target.parent) else Path(".")
    made = _make_parents(parent)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=parent))
    except OSError as err:
        _remove_empty(made)
        raise ResultsFileError(f"cannot write here: {err.strerror}", source=str(target)) from None
    try:
        # mkdtemp makes the folder 0700; give it the permissions a plain mkdir would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)
        yield tmp
        _swapping += 1
        try:
            if target.exists() and _exchange(tmp, target):
                pass  # tmp now holds the old folder
            elif target.exists():
                aside = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old",
                                              dir=parent))
                try:
                    os.replace(target, aside)  # onto the empty folder ``aside``
                    os.replace(tmp, target)
                except BaseException:
                    if not target.exists():  # the old one is aside: put it back
                        os.replace(aside, target)
                    with contextlib.suppress(OSError):
                        aside.rmdir()
                    raise
                tmp = aside
            else:
                os.replace(tmp, target)
        finally:
            _swapping -= 1
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        _remove_empty(made)
        raise
    # the old folder, or nothing: the swap is done, a failure here loses nothing
    shutil.rmtree(tmp, ignore_errors=True)
