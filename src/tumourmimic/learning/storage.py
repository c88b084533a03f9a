"""Save and load a converged correction with what it belongs to.

A learned correction is only valid for the motion it was learned on, on the rig it was
learned on, at the rate and trial length it was learned with. The file (``.npz``, no
pickles) holds the correction flag ``(4, N, n_axes)`` (m, m/s, m/s^2, m/s^3) and a JSON
metadata record; :func:`load_correction` compares the metadata with the caller's and
raises :class:`~tumourmimic.errors.LearnedCorrectionError` naming every field that
differs. Files are written atomically (temporary file in the same directory, fsync,
``os.replace``), so a crash never leaves half a file under the final name.

Identify motion and rig by strings the caller computes, for instance
``content_hash(x_ref_flag)`` and ``content_hash(rig_toml_text)``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tumourmimic.errors import LearnedCorrectionError
from tumourmimic.learning.filters import N_FLAG

FORMAT_NAME = "tumourmimic-learned-correction"
FORMAT_VERSION = 1


def content_hash(*parts: str | bytes | float | int | ArrayLike) -> str:
    """SHA-256 hex digest of strings, bytes, numbers and arrays (float64, C order).

    Parameters
    ----------
    *parts
        What identifies the object (e.g. the reference flag, the rig file text).

    Returns
    -------
    str
        64 hex digits.
    """
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, str):
            h.update(b"s" + part.encode())
        elif isinstance(part, bytes):
            h.update(b"b" + part)
        else:
            a = np.ascontiguousarray(np.asarray(part, dtype=float))
            h.update(b"a" + repr(a.shape).encode() + a.tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class CorrectionMetadata:
    """What a learned correction belongs to.

    Attributes
    ----------
    motion_id : str
        Identifies the motion (reference) it was learned on; compared exactly.
    rig_id : str
        Identifies the rig; compared exactly.
    rate_hz : float, Hz
        Sample rate of the correction; compared to 1e-9 relative.
    n_samples : int
        Trial length ``N``.
    periodic : bool
        Periodic (one period) or non-periodic (one replay) correction.
    algorithm : str
        Informative: the law that learned it.
    trials : int
        Informative: trials learned.
    rms_mm : tuple of float, mm
        Informative: RMS error per axis of the best trial.
    extra : dict
        Informative: anything else JSON-serialisable.
    """

    motion_id: str
    rig_id: str
    rate_hz: float
    n_samples: int
    periodic: bool
    algorithm: str = ""
    trials: int = 0
    rms_mm: tuple[float, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    def mismatches(self, other: CorrectionMetadata) -> list[str]:
        """Descriptions of the identifying fields in which ``self`` (file) and ``other`` differ."""
        out = []
        for name in ("motion_id", "rig_id"):
            a, b = getattr(self, name), getattr(other, name)
            if a != b:
                out.append(f"{name.removesuffix('_id')}: file has {a!r}, this run {b!r}")
        if not math.isclose(self.rate_hz, other.rate_hz, rel_tol=1e-9):
            out.append(f"rate: file has {self.rate_hz:g} Hz, this run {other.rate_hz:g} Hz")
        if self.n_samples != other.n_samples:
            out.append(f"samples per trial: file has {self.n_samples}, this run "
                       f"{other.n_samples}")
        if self.periodic != other.periodic:
            kind = {True: "periodic", False: "non-periodic"}
            out.append(f"trial kind: file has {kind[self.periodic]}, this run "
                       f"{kind[other.periodic]}")
        return out


@dataclass(frozen=True, eq=False)
class StoredCorrection:
    """A loaded correction.

    Attributes
    ----------
    flag : ndarray, shape (4, N, n_axes)
        Correction and its first three derivatives (m, m/s, m/s^2, m/s^3).
    metadata : CorrectionMetadata
    """

    flag: NDArray[np.float64]
    metadata: CorrectionMetadata


def save_correction(path: str | Path, flag: ArrayLike, metadata: CorrectionMetadata) -> Path:
    """Write a correction flag and its metadata atomically to ``path`` (npz).

    Parameters
    ----------
    path : str or Path
        Target file; written exactly under this name (no suffix appended).
    flag : array-like, shape (4, N, n_axes)
        Correction flag, e.g. ``ILCLearner.best_flag()``.
    metadata : CorrectionMetadata

    Returns
    -------
    Path
        The written file.
    """
    path = Path(path)
    flag = np.asarray(flag, dtype=float)
    if flag.ndim != 3 or flag.shape[0] != N_FLAG or flag.shape[1] != metadata.n_samples:
        raise ValueError(f"flag must have shape ({N_FLAG}, {metadata.n_samples}, n_axes), "
                         f"got {flag.shape}")
    if not np.all(np.isfinite(flag)):
        raise ValueError("flag contains non-finite values")
    meta = {"format": FORMAT_NAME, "version": FORMAT_VERSION, **asdict(metadata)}
    meta["rms_mm"] = list(metadata.rms_mm)
    text = json.dumps(meta, sort_keys=True)
    directory = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        raise LearnedCorrectionError(f"cannot write learned correction: {exc.strerror}",
                                     source=str(path)) from exc
    try:
        # mkstemp creates the file 0600: give it the permissions every other output has
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_name, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, flag=flag, metadata=np.array(text))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp_name, path)
    except OSError as exc:
        raise LearnedCorrectionError(f"cannot write learned correction: {exc}",
                                     source=str(path)) from exc
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
    return path


def read_correction(path: str | Path) -> StoredCorrection:
    """Read a correction file without checking what it belongs to.

    Raises
    ------
    LearnedCorrectionError
        The file is missing, unreadable or not a learned-correction file.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            flag = np.array(data["flag"], dtype=float)
            text = str(data["metadata"][()])
    except FileNotFoundError as exc:
        raise LearnedCorrectionError("learned-correction file not found",
                                     source=str(path)) from exc
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise LearnedCorrectionError(f"not a learned-correction file ({exc})",
                                     source=str(path)) from exc
    try:
        meta = json.loads(text)
        if meta.pop("format", None) != FORMAT_NAME:
            raise ValueError("wrong format tag")
        version = meta.pop("version", None)
        if version != FORMAT_VERSION:
            raise ValueError(f"format version {version}, this program reads {FORMAT_VERSION}")
        meta["rms_mm"] = tuple(meta.get("rms_mm", ()))
        metadata = CorrectionMetadata(**meta)
    except (ValueError, TypeError) as exc:
        raise LearnedCorrectionError(f"not a learned-correction file ({exc})",
                                     source=str(path)) from exc
    if flag.ndim != 3 or flag.shape[0] != N_FLAG or flag.shape[1] != metadata.n_samples:
        raise LearnedCorrectionError(f"correction of shape {flag.shape} does not match its "
                                     f"metadata (N = {metadata.n_samples})", source=str(path))
    return StoredCorrection(flag=flag, metadata=metadata)


def load_correction(path: str | Path, *, motion_id: str, rig_id: str, rate_hz: float,
                    n_samples: int, periodic: bool, n_axes: int = 3) -> StoredCorrection:
    """Read a correction file and check that it belongs to this motion, rig and rate.

    Parameters
    ----------
    path : str or Path
    motion_id, rig_id : str
        Identifiers of this run's motion and rig (as given when saving).
    rate_hz : float, Hz
        This run's sample rate of the trial data.
    n_samples : int
        This run's samples per trial.
    periodic : bool
        This run's trial kind.
    n_axes : int
        Axes expected in the file.

    Returns
    -------
    StoredCorrection

    Raises
    ------
    LearnedCorrectionError
        Unreadable file, or metadata that differ; the message lists every difference.
    """
    stored = read_correction(path)
    wanted = CorrectionMetadata(motion_id=motion_id, rig_id=rig_id, rate_hz=float(rate_hz),
                                n_samples=int(n_samples), periodic=bool(periodic))
    problems = stored.metadata.mismatches(wanted)
    if stored.flag.shape[2] != n_axes:
        problems.append(f"axes: file has {stored.flag.shape[2]}, this run {n_axes}")
    if problems:
        raise LearnedCorrectionError("learned correction does not belong to this run: "
                                     + "; ".join(problems), source=str(Path(path)))
    return stored
