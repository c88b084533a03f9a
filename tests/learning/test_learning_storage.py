"""Saving and loading a learned correction with its motion, rig and rate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tumourmimic.errors import LearnedCorrectionError
from tumourmimic.learning import (
    CorrectionMetadata,
    ILCLearner,
    ILCSettings,
    StoredCorrection,
    content_hash,
    load_correction,
    read_correction,
    save_correction,
)

N = 400


def _meta(**over: object) -> CorrectionMetadata:
    base = dict(motion_id=content_hash("lujan", 4.0, np.arange(3.0)), rig_id="rig-abc",
                rate_hz=1000.0, n_samples=N, periodic=True, algorithm="heuristic", trials=10,
                rms_mm=(0.01, 0.02, 0.03), extra={"period_s": 0.4})
    base.update(over)
    return CorrectionMetadata(**base)  # type: ignore[arg-type]


def _flag() -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.standard_normal((4, N, 3)) * np.array([1e-4, 1e-3, 1e-2, 1e-1])[:, None, None]


def _load(path: Path, **over: object) -> StoredCorrection:
    wanted = dict(motion_id=_meta().motion_id, rig_id="rig-abc", rate_hz=1000.0,
                  n_samples=N, periodic=True)
    wanted.update(over)
    return load_correction(path, **wanted)  # type: ignore[arg-type]


def test_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "learned.npz"
    flag = _flag()
    out = save_correction(path, flag, _meta())
    assert out == path and path.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["learned.npz"]  # no temporary left
    stored = _load(path)
    assert np.array_equal(stored.flag, flag)
    assert stored.metadata == _meta()
    # and a learner starts from it
    learner = ILCLearner(N, 1e-3, ILCSettings(periodic=True))
    learner.load_correction(stored.flag)
    assert np.array_equal(learner.flag_for_trial(1), flag)


def test_a_mismatched_motion_is_refused_with_what_differs(tmp_path: Path) -> None:
    path = tmp_path / "learned.npz"
    save_correction(path, _flag(), _meta())
    with pytest.raises(LearnedCorrectionError) as info:
        _load(path, motion_id="another-motion")
    msg = str(info.value)
    assert "motion" in msg and "another-motion" in msg and str(path) in msg
    assert "rig:" not in msg and "rate:" not in msg


def test_every_difference_is_listed(tmp_path: Path) -> None:
    path = tmp_path / "learned.npz"
    save_correction(path, _flag(), _meta())
    with pytest.raises(LearnedCorrectionError) as info:
        _load(path, rig_id="rig-xyz", rate_hz=500.0, n_samples=200, periodic=False)
    msg = str(info.value)
    for part in ("rig: file has 'rig-abc', this run 'rig-xyz'", "rate: file has 1000 Hz",
                 "samples per trial", "trial kind"):
        assert part in msg
    with pytest.raises(LearnedCorrectionError, match="axes"):
        load_correction(path, motion_id=_meta().motion_id, rig_id="rig-abc", rate_hz=1000.0,
                        n_samples=N, periodic=True, n_axes=1)


def test_overwrite_is_atomic_and_garbage_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "learned.npz"
    save_correction(path, _flag(), _meta())
    save_correction(path, 2 * _flag(), _meta(trials=20))
    assert read_correction(path).metadata.trials == 20
    assert len(list(tmp_path.iterdir())) == 1
    bad = tmp_path / "bad.npz"
    bad.write_text("not a zip")
    with pytest.raises(LearnedCorrectionError, match="not a learned-correction file"):
        read_correction(bad)
    other = tmp_path / "other.npz"
    np.savez(other, something=np.zeros(3))
    with pytest.raises(LearnedCorrectionError, match="not a learned-correction file"):
        read_correction(other)
    with pytest.raises(LearnedCorrectionError, match="not found"):
        read_correction(tmp_path / "missing.npz")
    with pytest.raises(LearnedCorrectionError, match="cannot write"):
        save_correction(tmp_path / "no-such-dir" / "x.npz", _flag(), _meta())


def test_content_hash_tells_motions_apart() -> None:
    a = content_hash(np.linspace(0, 1, 5), "lujan")
    assert a == content_hash(np.linspace(0, 1, 5), "lujan")
    assert a != content_hash(np.linspace(0, 1, 5) + 1e-12, "lujan")
    assert a != content_hash("lujan", np.linspace(0, 1, 5))
    assert len(a) == 64
