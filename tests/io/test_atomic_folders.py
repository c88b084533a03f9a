"""A results folder is one unit: complete old or complete new, never a mix; refusals
change nothing on disk; every output has the same file mode."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from tumourmimic.errors import ResultsFileError
from tumourmimic.io import atomic
from tumourmimic.io.atomic import atomic_directory, check_output_path, write_text_atomic


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_new_folder_appears_complete_with_plain_permissions(tmp_path):
    target = tmp_path / "a" / "b" / "out"
    with atomic_directory(target) as tmp:
        assert tmp.parent == target.parent and tmp.name.startswith(".out.")
        (tmp / "x.txt").write_text("x")
        assert not target.exists()  # nothing there until the end
    assert sorted(os.listdir(target)) == ["x.txt"]
    umask = os.umask(0)
    os.umask(umask)
    assert _mode(target) == 0o777 & ~umask
    assert os.listdir(target.parent) == ["out"]


@pytest.mark.parametrize("exchange", [True, False])
def test_force_replaces_the_folder_as_a_whole(tmp_path, monkeypatch, exchange):
    if not exchange:  # the two-rename path of systems without RENAME_EXCHANGE
        monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)
    target = tmp_path / "R"
    target.mkdir()
    (target / "stale.png").write_text("old")
    (target / "summary.json").write_text("old")
    with pytest.raises(ResultsFileError, match="pass `force`"):
        with atomic_directory(target):
            pass
    with atomic_directory(target, force=True) as tmp:
        (tmp / "summary.json").write_text("new")
    assert sorted(os.listdir(target)) == ["summary.json"]
    assert (target / "summary.json").read_text() == "new"
    assert os.listdir(tmp_path) == ["R"]


def test_an_interrupted_write_leaves_the_old_folder(tmp_path):
    target = tmp_path / "R"
    target.mkdir()
    (target / "summary.json").write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_directory(target, force=True) as tmp:
            (tmp / "summary.json").write_text("half")
            raise KeyboardInterrupt
    assert os.listdir(tmp_path) == ["R"] and (target / "summary.json").read_text() == "old"
    # and the parents a failed write created are gone again
    deep = tmp_path / "new" / "deeper" / "R"
    with pytest.raises(RuntimeError):
        with atomic_directory(deep):
            raise RuntimeError("disk full")
    assert os.listdir(tmp_path) == ["R"]


def test_check_output_path_refusals(tmp_path):
    (tmp_path / "f.csv").write_text("1")
    (tmp_path / "d").mkdir()
    cases = [("", "empty path"), (str(tmp_path / "f.csv"), "pass `force`"),
             (str(tmp_path / "d"), "is a folder")]
    for text, message in cases:
        with pytest.raises(ResultsFileError, match=message) as err:
            check_output_path(text, "--export")
        assert str(err.value).startswith("--export: ")
    with pytest.raises(ResultsFileError, match="not a folder"):
        check_output_path(tmp_path / "f.csv", "--out", directory=True, force=True)
    with pytest.raises(ResultsFileError, match="input of this command"):
        check_output_path(tmp_path / "f.csv", "--export", force=True,
                          inputs=(str(tmp_path / "." / "f.csv"),))
    assert check_output_path(tmp_path / "f.csv", "--export", force=True) == tmp_path / "f.csv"
    assert check_output_path(tmp_path / "x" / "y", "--out", directory=True)
    assert not (tmp_path / "x").exists()  # checking creates nothing
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(ResultsFileError, match="permission denied"):
            check_output_path(locked / "out", "--out", directory=True)


def test_learned_correction_has_the_mode_of_every_other_output(tmp_path):
    from tumourmimic.learning.storage import CorrectionMetadata, save_correction

    meta = CorrectionMetadata(motion_id="m", rig_id="r", rate_hz=1000.0, n_samples=5,
                              periodic=True, algorithm="heuristic", trials=1, rms_mm=(0.1,))
    npz = save_correction(tmp_path / "c.npz", np.zeros((4, 5, 3)), meta)
    text = tmp_path / "t.txt"
    write_text_atomic(text, "x")
    assert _mode(npz) == _mode(text) == 0o666 & ~_umask()


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask
