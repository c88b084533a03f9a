"""Results that survive interruption, through the CLI in a subprocess, as a user meets them.

SIGINT / SIGTERM stop a run promptly with one line and exit status 130 / 143; an output
folder is the complete old one, the complete new one or a complete, clearly marked
interrupted result, never a mix; study workers print no traceback; impossible faults
and self-overwriting exports are refused. Every test synchronises on something the
process shows (its progress bar on a pseudo-terminal, its temporary folder appearing),
bounds the process in time and kills it in a finally.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest
from cli_process import REPO_SRC, CliProcess, error_lines

#: A closed loop that runs for minutes: a signal sent after trial 2 surely lands in it.
LONG_PID_RUN = ["run", "--controller", "pid", "--ilc", "off", "--trials", "400"]


def _cli(args: list[str], cwd: Path, timeout: float = 600.0) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": f"{REPO_SRC}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    return subprocess.run([sys.executable, "-m", "tumourmimic", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _one_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = error_lines(stderr)
    assert len(lines) == 1, stderr
    return lines[0]


def _siblings(folder: Path) -> list[Path]:
    return [p for p in folder.parent.iterdir() if p.name.startswith(f".{folder.name}.")]


def _run_folder(folder: Path) -> dict:
    """What a results folder holds, checked for consistency file by file."""
    summary = json.loads((folder / "summary.json").read_text())
    rows = list(csv.DictReader((folder / "metrics.csv").open()))
    with h5py.File(folder / "results.h5", "r") as f:
        h5_summary = json.loads(f.attrs["summary_json"])
        seed = int(f.attrs["seed"])
    assert h5_summary["trials"] == summary["trials"]
    assert seed == summary["seed"]
    assert [int(r["trial"]) for r in rows] == [t["trial"] for t in summary["trials"]]
    return summary


@pytest.mark.slow
def test_force_replacement_interrupted_while_writing_never_mixes(tmp_path):
    """``run --trials 2 --out R``, then ``--trials 5 --seed 5 --out R --force`` with SIGINT
    as soon as the second run starts writing: R is the first run, complete, or the second,
    complete; no temporary folder is left."""
    first = _cli(["run", "--trials", "2", "--out", "R"], tmp_path)
    assert first.returncode == 0, first.stderr
    out = tmp_path / "R"
    assert _run_folder(out)["seed"] == 0
    again = _cli(["run", "--trials", "2", "--out", "R"], tmp_path)
    assert again.returncode == 2 and "--force" in _one_line(again.stderr)

    proc = CliProcess(["run", "--trials", "5", "--seed", "5", "--out", "R", "--force"],
                      tmp_path)
    try:
        proc.wait_for(lambda: any(p.suffix == ".tmp" for p in _siblings(out)))
        proc.send(signal.SIGINT)
        status, _, stderr = proc.finish()
    finally:
        proc.close()
    assert status == 130
    line = _one_line(stderr)
    assert line.startswith("tumourmimic: interrupted by SIGINT")
    summary = _run_folder(out)
    assert (summary["seed"], len(summary["trials"])) in ((0, 2), (5, 5))
    assert _siblings(out) == []


@pytest.mark.slow
def test_sigint_3_4_s_into_a_run(tmp_path):
    """The probe's repro: SIGINT 3.4 s into ``run --trials 5 --out S``: exit 130, one line,
    no traceback; S is absent, or a complete result marked interrupted, or (a signal that
    came while the finished run was being written) the whole run, and the line says so."""
    proc = CliProcess(["run", "--trials", "5", "--out", "S"], tmp_path)
    try:
        time.sleep(3.4)
        proc.send(signal.SIGINT)
        status, _, stderr = proc.finish()
    finally:
        proc.close()
    assert status == 130, stderr
    line = _one_line(stderr)
    assert line.startswith("tumourmimic: interrupted by SIGINT")
    out = tmp_path / "S"
    if out.exists():
        summary = _run_folder(out)
        # 3.4 s is near the end of a warm run: the signal may come while it is written
        if summary["complete"]:
            assert len(summary["trials"]) == 5 and not (out / "INTERRUPTED.txt").exists()
            assert "the complete results were written" in line, line
        else:
            assert (out / "INTERRUPTED.txt").is_file()
    assert _siblings(out) == []


@pytest.mark.parametrize("signum, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_in_the_compiled_loop_writes_a_marked_interrupted_result(tmp_path, signum,
                                                                      status):
    """A signal while the compiled loop runs trial 3: the safe state within one chunk,
    a complete folder marked interrupted, one line, exit 130 / 143."""
    proc = CliProcess([*LONG_PID_RUN, "--out", "S"], tmp_path)
    try:
        proc.wait_for_progress(3)  # identification step + 2 trials done
        proc.send(signum)
        code, stdout, stderr = proc.finish()
    finally:
        proc.close()
    name = signal.Signals(signum).name
    assert code == status
    line = _one_line(stderr)
    assert line.startswith(f"tumourmimic: interrupted by {name}: run stopped at t = ")
    assert "safe state (valves closed)" in line and "written to S" in line
    assert stdout == ""
    out = tmp_path / "S"
    summary = _run_folder(out)
    assert summary["complete"] is False
    stop = summary["stopped"]
    assert stop["action"] == "estop" and stop["reason"] == name
    assert stop["trials_requested"] == 400 and 2 <= len(summary["trials"]) < 400
    assert summary["fault"] is None  # an operator stop, not a detected fault
    assert (out / "INTERRUPTED.txt").read_text().startswith(f"INTERRUPTED by {name}")
    with h5py.File(out / "results.h5", "r") as f:
        assert bool(f.attrs["complete"]) is False
        cut = [g for g in f.values() if isinstance(g, h5py.Group)
               and "complete" in g.attrs and not g.attrs["complete"]]
        assert len(cut) == 1 and cut[0].attrs["cause"] == "operator-stop"
        u = cut[0]["u"][()]
        t = cut[0]["t"][()]
        assert (u[t >= stop["t_s"] - 1e-9] == 0.0).all()  # valves closed from the stop on


def test_sigint_while_the_hdf5_file_is_written_leaves_the_old_folder(tmp_path, monkeypatch,
                                                                      cli_runner):
    """SIGINT arriving in the middle of the HDF5 write (sent from inside h5py's dataset
    creation): the half-written temporary folder is removed, the old folder untouched."""
    from tumourmimic.cli import main

    out = tmp_path / "R"
    out.mkdir()
    (out / "old.txt").write_text("the earlier run\n")
    calls = {"n": 0}
    original = h5py.Group.create_dataset

    def create_dataset(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 7:
            os.kill(os.getpid(), signal.SIGINT)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", create_dataset)
    result = cli_runner.invoke(main, ["run", "--controller", "pid", "--ilc", "off",
                                      "--trials", "1", "--json", "--out", str(out),
                                      "--force"])
    assert calls["n"] == 7
    assert result.exit_code == 130, result.output
    assert result.stderr.strip().splitlines()[-1] == (
        "tumourmimic: interrupted by SIGINT: nothing written")
    assert "Traceback" not in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R"]
    assert sorted(p.name for p in out.iterdir()) == ["old.txt"]


@pytest.mark.slow
@pytest.mark.parametrize("signum, status, group", [
    (signal.SIGINT, 130, True),
    # SIGTERM once caught a worker between its start and its start-up data (an EOFError
    # traceback from multiprocessing's spawn_main, 1 run in 10): it is held back while
    # workers start, so this case runs many times in the repeat test below.
    (signal.SIGTERM, 143, False),
])
def test_signal_during_a_study_with_workers(tmp_path, signum, status, group):
    """``study --samples 4 --trials 1 --workers 2 --out T``: Ctrl-C (SIGINT to the whole
    process group, as a terminal sends it) or SIGTERM to the command once both workers
    are up: one line, no traceback from any worker, no folder, no worker left."""
    proc = CliProcess(["study", "--samples", "4", "--trials", "1", "--workers", "2",
                       "--out", "T"], tmp_path)
    workers: list[int] = []
    try:
        # the resource tracker and two workers
        proc.wait_for(lambda: len(proc.children()) >= 3, poll_s=0.05)
        workers = proc.children()
        proc.send(signum, group=group)
        code, stdout, stderr = proc.finish()
    finally:
        proc.close()
    assert code == status, stderr
    assert _one_line(stderr) == (f"tumourmimic: interrupted by {signal.Signals(signum).name}: "
                                 "nothing written")
    assert stdout == ""
    assert not (tmp_path / "T").exists() and _siblings(tmp_path / "T") == []
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline and any(Path(f"/proc/{p}").exists()
                                              and "Z" not in _state(p) for p in workers):
        time.sleep(0.1)
    assert not [p for p in workers if Path(f"/proc/{p}").exists() and "Z" not in _state(p)]


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return "Z"


def test_fault_after_the_end_of_the_run_is_refused(tmp_path):
    """``run --trials 2 --ilc off --fault valve-stuck@1000``: exit 2, one line."""
    res = _cli(["run", "--trials", "2", "--ilc", "off", "--fault", "valve-stuck@1000"],
               tmp_path)
    assert res.returncode == 2
    line = _one_line(res.stderr)
    assert line.startswith("tumourmimic: error: --fault: valve-stuck:3A@1000: t = 1000 s is "
                           "after the end of the run")
    assert "--allow-late-faults" in line
    assert list(tmp_path.iterdir()) == []


def test_fault_in_the_lead_out_is_refused_unless_allowed(tmp_path):
    args = ["run", "--controller", "pid", "--trials", "1", "--ilc", "off", "--json",
            "--fault", "valve-stuck@9"]  # lead-in 4 s, one trial to 8 s, lead-out to 12 s
    res = _cli(args, tmp_path)
    assert res.returncode == 2 and "unscored lead-out" in _one_line(res.stderr)
    late = _cli([*args[:-2], "--fault", "supply-loss@30", "--allow-late-faults"], tmp_path)
    assert late.returncode == 0, late.stderr
    fault = json.loads(late.stdout)["fault"]
    assert fault["injected"][0]["status"].startswith("not injected")
    assert fault["detected"] is None and fault["detection_delay_s"] is None


def test_motion_export_never_overwrites_its_input_or_an_existing_file(tmp_path):
    made = _cli(["motion", "sin", "--duration", "4", "--export", "A.csv"], tmp_path)
    assert made.returncode == 0, made.stderr
    before = (tmp_path / "A.csv").read_bytes()
    same = _cli(["motion", "A.csv", "--export", "A.csv", "--force"], tmp_path)
    assert same.returncode == 2
    assert "input of this command" in _one_line(same.stderr)
    again = _cli(["motion", "sin", "--duration", "4", "--export", "A.csv"], tmp_path)
    assert again.returncode == 2 and "--force" in _one_line(again.stderr)
    assert (tmp_path / "A.csv").read_bytes() == before
    forced = _cli(["motion", "sin", "--duration", "5", "--export", "A.csv", "--force"],
                  tmp_path)
    assert forced.returncode == 0 and (tmp_path / "A.csv").read_bytes() != before
    empty = _cli(["motion", "sin", "--export", ""], tmp_path)
    assert empty.returncode == 2 and "Traceback" not in empty.stderr


def test_unusable_output_paths_are_refused_before_anything_runs(tmp_path):
    """``--out ''``, a file as --out, an existing folder or --save-learned file without
    --force: exit 2, one line naming the option, nothing changed on disk."""
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "keep.txt").write_text("x")
    (tmp_path / "f.txt").write_text("x")
    (tmp_path / "c.npz").write_bytes(b"old")
    cases = [(["run", "--out", ""], "--out: an empty path"),
             (["study", "--out", ""], "--out: an empty path"),
             (["run", "--out", "f.txt"], "--out: 'f.txt' exists and is not a folder"),
             (["run", "--out", "old"], "--out: 'old' exists; pass --force"),
             (["study", "--out", "old"], "--out: 'old' exists; pass --force"),
             (["run", "--save-learned", "c.npz"], "--save-learned: 'c.npz' exists; pass --force")]
    before = sorted(p.name for p in tmp_path.rglob("*"))
    for args, message in cases:
        res = _cli(args, tmp_path)
        assert res.returncode == 2, (args, res.stderr)
        assert _one_line(res.stderr).startswith(f"tumourmimic: error: {message}"), res.stderr
    assert sorted(p.name for p in tmp_path.rglob("*")) == before
    assert (tmp_path / "c.npz").read_bytes() == b"old"
