"""`tumourmimic report`: its numbers against an independent reading of results.h5."""

from __future__ import annotations

import json
import shutil
import subprocess

import h5py
import numpy as np
import pytest

from tumourmimic.cli import main
from tumourmimic.report.qa import compute_qa, load_run, settings_hash

AXES = ("LR", "AP", "CC")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A short recorded run: PID baseline, no ILC, 2 trials (no valve identification)."""
    from click.testing import CliRunner

    out = tmp_path_factory.mktemp("qa") / "run"
    res = CliRunner().invoke(main, ["run", "--controller", "pid", "--ilc", "off", "--trials",
                                    "2", "--json", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out


def _independent(run_dir, tol_mm, tol_ms):
    """The QA numbers from the HDF5 file with plain numpy and a per-sample gamma loop."""
    with h5py.File(run_dir / "results.h5") as f:
        groups = sorted((g for g in f.values() if isinstance(g, h5py.Group) and "t" in g),
                        key=lambda g: g["t"][0])
        t = np.concatenate([g["t"][:] for g in groups])
        ref = np.concatenate([g["r_ref"][:] for g in groups]) * 1e3
        true = np.concatenate([g["r_true"][:] for g in groups]) * 1e3
        use = np.concatenate([g["scored"][:].astype(bool) & ("piece" not in g.attrs)
                              for g in groups])
    e = (true - ref)[use]
    stats = {a: {"mean_mm": e[:, i].mean(), "sd_mm": e[:, i].std(),
                 "rms_mm": np.sqrt((e[:, i] ** 2).mean()), "max_abs_mm": abs(e[:, i]).max(),
                 "p01_mm": np.quantile(e[:, i], 0.01), "p99_mm": np.quantile(e[:, i], 0.99)}
             for i, a in enumerate(AXES)}
    ok = 0
    idx = np.flatnonzero(use)
    for i in idx:
        near = np.abs(t - t[i]) <= tol_ms * 1e-3 + 1e-9
        ok += np.min(np.linalg.norm(true[near] - ref[i], axis=1)) <= tol_mm
    return stats, 100.0 * ok / idx.size, idx.size


@pytest.mark.parametrize("tol_mm", [0.5, 0.04])
def test_report_numbers_equal_an_independent_computation(run_dir, tol_mm):
    qa = compute_qa(load_run(run_dir), tolerance_mm=tol_mm, tolerance_ms=20.0).as_dict()
    stats, rate, n = _independent(run_dir, tol_mm, 20.0)
    assert qa["scored_samples"] == n == 8000
    for a in AXES:
        for k, v in stats[a].items():
            assert qa["axis_stats"][a][k] == pytest.approx(v, rel=1e-9, abs=1e-12), (a, k)
    assert qa["pass_rate_percent"] == pytest.approx(rate, abs=1e-9)
    # the per-trial RMS agrees with what the run itself stored
    summary = json.loads((run_dir / "summary.json").read_text())
    for row, trial in zip(qa["trials"], summary["trials"], strict=True):
        assert row["rms_mm"] == pytest.approx(trial["rms_mm"], rel=1e-5)
    assert qa["verdict"] == ("PASS" if rate >= 95.0 else "FAIL")
    assert qa["settings_sha256"] == settings_hash(qa["settings"])
    assert qa["settings"]["controller"] == "pid" and qa["settings"]["trials_requested"] == 2


def test_the_tight_tolerance_fails_and_says_why(run_dir):
    qa = compute_qa(load_run(run_dir), tolerance_mm=0.001, tolerance_ms=0.0)
    assert qa.verdict == "FAIL"
    assert any("below 95 %" in r for r in qa.reasons)


def test_the_html_record_is_one_self_contained_page(cli_runner, run_dir, tmp_path):
    out = tmp_path / "record.html"
    res = cli_runner.invoke(main, ["report", str(run_dir), "--json", "--out", str(out)])
    assert res.exit_code == 0, res.output
    qa = json.loads(res.stdout)
    page = out.read_text()
    assert qa["verdict"] in page and qa["settings_sha256"] in page
    assert page.count("data:image/png;base64,") >= 3
    assert "http://" not in page and "https://" not in page  # nothing loaded from outside


@pytest.mark.skipif(shutil.which("pdftoppm") is None, reason="pdftoppm (poppler-utils) absent")
def test_the_pdf_renders_as_png_pages(cli_runner, run_dir, tmp_path):
    pdf = tmp_path / "report.pdf"
    res = cli_runner.invoke(main, ["report", str(run_dir), "--out", str(pdf)])
    assert res.exit_code == 0, res.output
    subprocess.run(["pdftoppm", "-r", "40", "-png", str(pdf), str(tmp_path / "page")],
                   check=True, timeout=60)
    pages = sorted(tmp_path.glob("page-*.png"))
    assert len(pages) >= 4  # the record, then error, tracking, histograms, per trial
    from matplotlib.image import imread

    first = imread(pages[0])
    # a real page: mostly white with dark text on it
    assert first.shape[0] > first.shape[1] > 200
    dark = (first[..., :3].mean(axis=2) < 0.5).mean()
    assert 0.005 < dark < 0.3


def test_bad_input_is_one_line_and_writes_nothing(cli_runner, run_dir, tmp_path):
    for args, where in (
            ([str(tmp_path / "nope")], "nope"),
            ([str(tmp_path)], "no results.h5"),
            ([str(run_dir), "--out", str(tmp_path / "r.docx")], "--out"),
    ):
        res = cli_runner.invoke(main, ["report", *args])
        assert res.exit_code == 2, res.output
        assert res.stderr.startswith("tumourmimic: error: ") and where in res.stderr
        assert len(res.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.glob("r.*"))
    bad = tmp_path / "broken"
    bad.mkdir()
    (bad / "results.h5").write_bytes(b"not hdf5")
    res = cli_runner.invoke(main, ["report", str(bad), "--out", str(tmp_path / "r.pdf")])
    assert res.exit_code == 2 and "cannot read" in res.stderr
    assert not (tmp_path / "r.pdf").exists()
