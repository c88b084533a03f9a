"""Property test of every CLI command: random option values and random TOML files.

The commands are taken from :data:`tumourmimic.cli.commands.ALL` and the ``twin``
subcommands, and the values from each option's click type, so a command added later is
covered without editing this file. Given any values, a command exits 0, 2 (one line
``tumourmimic: error: ...``) or 3 (a detected fault), prints no traceback, and its
``--json`` output parses with a strict JSON parser (no NaN, no Infinity).

Cost: a command runs in-process (click's CliRunner) with a few options held short
(``COST_LIMITS``): one or two trials of a 1 s period, one worker, no sensor noise. A
command this file does not know runs only with at least one value its click type refuses,
so that it cannot start a long job (a server, a benchmark): it must then say no in one
line. ``bench`` runs only like that too; its measurements are tested in its own tests.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import shutil
import signal
from collections.abc import Iterator
from importlib import resources
from pathlib import Path
from typing import Any

import click
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tumourmimic.cli import main
from tumourmimic.cli.commands import ALL
from tumourmimic.cli.types import Count, Number, Triple
from tumourmimic.control import parameters as cp
from tumourmimic.io.toml_schema import Key, keys_of
from tumourmimic.rig import params as rp

# ----------------------------------------------------------------------------- commands


def _commands() -> list[tuple[list[str], click.Command]]:
    out: list[tuple[list[str], click.Command]] = []
    for command in ALL:
        out.append(([command.name], command))  # type: ignore[list-item]
        if isinstance(command, click.Group):
            for name, sub in sorted(command.commands.items()):
                out.append(([command.name, name], sub))  # type: ignore[list-item]
    return out


COMMANDS = _commands()

#: Commands whose valid runs are cheap enough here (with COST_LIMITS). Those that take
#: arguments get real ones (:data:`ARGUMENTS`): a results folder, a plan, a recording.
RUNNABLE = {("motion",), ("twin",), ("run",), ("study",), ("identify",), ("plan",),
            ("report",), ("learn",), ("twin", "play")}

#: Options held to cheap values, valid ones and a few refused ones; the rest are random.
COST_LIMITS: dict[str, tuple[list[str], list[str]]] = {
    "trials": (["1", "2"], ["0", "x"]),
    "samples": (["1"], ["0"]),
    "workers": (["1"], ["0"]),
    "period": (["1", "1.5"], ["0.1", "nan"]),
    "duration": (["0.5", "1", "3"], ["-1", "nan", "1e9"]),
    "repeats": (["1"], []),
}
#: Options always given to a runnable command unless drawn (no noise: faster, same paths).
ALWAYS = {("run",): ["--no-noise", "--period", "1", "--trials", "1"],
          ("study",): ["--period", "1", "--workers", "1", "--samples", "1", "--trials", "1"],
          ("identify",): ["--no-noise"],
          ("plan",): ["--period", "1"],
          ("twin",): ["--demo"],
          ("twin", "play"): []}

# ----------------------------------------------------------------------------- values

_TEXT = st.sampled_from(["", "x", "-1", "1e400", "nan", "1,2", "é", "--json"])


def _outside(low: float | None, high: float | None) -> st.SearchStrategy[str]:
    values = []
    if low is not None:
        values += [low - 1.0, low - abs(low) * 0.5 - 1e-3]
    if high is not None:
        values += [high + 1.0, high * 2 + 1.0]
    return st.sampled_from([f"{v:g}" for v in values] or ["nan"])


def valid_value(param: click.Parameter) -> st.SearchStrategy[str] | None:
    """A strategy of values the option's click type accepts (None: no valid draw)."""
    t = param.type
    if isinstance(t, Number | click.FloatRange):
        lo = -1e6 if t.min is None else t.min
        hi = 1e6 if t.max is None else t.max
        return st.floats(lo, hi, exclude_min=bool(t.min_open), exclude_max=bool(t.max_open),
                         allow_nan=False).map(repr)
    if isinstance(t, Count | click.IntRange):
        lo = 0 if t.min is None else t.min
        hi = lo + 10**6 if t.max is None else t.max
        return st.integers(lo, min(hi, lo + 1000)).map(str)
    if isinstance(t, click.Choice):
        return st.sampled_from(list(t.choices))
    if isinstance(t, Triple):
        return st.tuples(*[st.floats(-30, 30, allow_nan=False)] * 3).map(
            lambda v: ",".join(repr(x) for x in v))
    return None


def invalid_value(param: click.Parameter) -> st.SearchStrategy[str] | None:
    """A strategy of values the option's click type refuses (None: it refuses nothing)."""
    t = param.type
    if isinstance(t, Number | click.FloatRange):
        return st.one_of(st.sampled_from(["nan", "inf", "-inf", "x", ""]),
                         _outside(t.min, t.max))
    if isinstance(t, Count | click.IntRange):
        return st.one_of(st.sampled_from(["1.5", "x", ""]), _outside(t.min, t.max))
    if isinstance(t, click.Choice):
        return st.sampled_from(["", "NOT-A-CHOICE"])
    if isinstance(t, Triple):
        return st.sampled_from(["1,2", "1,2,x", "nan,0,0", "1,2,3,4"])
    return None


# ----------------------------------------------------------------------------- files


def _number_text(draw: Any, key: Key) -> str:
    r = key.range
    inside = st.floats(r.low, r.high, allow_nan=False) if r is not None else st.floats(
        -1e3, 1e3)
    v = draw(st.one_of(inside, st.floats(allow_nan=True, allow_infinity=True),
                       st.integers(-10**12, 10**12)))
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)


@st.composite
def toml_value(draw: Any, key: Key, valid: bool = False) -> str:
    """A TOML value for ``key``: of its type (in or out of its range) or of another type;
    ``valid``: of its type and inside its range."""
    if valid:
        return _valid_toml_value(draw, key)
    kind = draw(st.sampled_from(["own", "own", "own", "list", "other"]))
    if kind == "other":
        return draw(st.sampled_from(['"text"', "true", "[]", "[1, 2]", "{a = 1}"]))
    if key.kind is bool:
        return draw(st.sampled_from(["true", "false"]))
    if key.kind is str:
        choices = [f'"{c}"' for c in key.choices] + ['"nope"']
        return draw(st.sampled_from(choices))
    if key.cylinders:
        return "[" + ", ".join(str(v) for v in draw(st.lists(st.integers(0, 4), max_size=4))) + "]"
    one = _number_text(draw, key)
    if kind == "list" and key.count:
        n = draw(st.sampled_from([key.count, key.count, 1, key.count + 1]))
        return "[" + ", ".join(_number_text(draw, key) for _ in range(n)) + "]"
    return one


def _valid_toml_value(draw: Any, key: Key) -> str:
    if key.kind is bool:
        return draw(st.sampled_from(["true", "false"]))
    if key.kind is str:
        return draw(st.sampled_from([f'"{c}"' for c in key.choices]))
    if key.cylinders:
        chosen = draw(st.sets(st.integers(1, key.count or 3), max_size=key.count or 3))
        return "[" + ", ".join(str(v) for v in sorted(chosen)) + "]"
    r = key.range
    if r is None:
        return repr(key.default) if isinstance(key.default, int | float) else "1.0"
    lo, hi = r.low, r.high
    v = draw(st.floats(lo, hi, allow_nan=False, allow_infinity=False,
                       exclude_min=r.low_open,
                       exclude_max=r.high_open))
    return str(round(v)) if key.kind is int and math.isfinite(v) else repr(v)


def _edit(text: str, table: str, key: str, value: str | None) -> str:
    """``text`` with ``key`` of ``[table]`` set to ``value`` (added when absent)."""
    lines = text.splitlines()
    current = ""
    for i, line in enumerate(lines):
        head = re.match(r"^\[([a-z_.]+)\]", line)
        if head:
            current = head.group(1)
        elif current == table and re.match(rf"^{re.escape(key)}\s*=", line):
            if value is None:
                del lines[i]
            else:
                lines[i] = f"{key} = {value}"
            return "\n".join(lines) + "\n"
    if value is None:
        return text
    if f"[{table}]" not in text:
        return text + f"\n[{table}]\n{key} = {value}\n"
    out = []
    for line in lines:
        out.append(line)
        if line.strip() == f"[{table}]":
            out.append(f"{key} = {value}")
    return "\n".join(out) + "\n"


RIG_TABLES = {"geometry": rp.Geometry, "cylinders": rp.CylinderParams,
              "valves": rp.ValveParams, "pneumatics": rp.PneumaticParams, "load": rp.LoadParams,
              "sensors": rp.SensorParams, "workspace": rp.WorkspaceParams}
CONTROLLER_TABLES = {"rates": (cp.RateParams, None), "cascaded": (cp.CascadedParams, None),
                     "experimental": (cp.CascadedParams, cp.EXPERIMENTAL),
                     "pid": (cp.PIDParams, None)}


@st.composite
def rig_toml(draw: Any, valid: bool = False) -> str:
    """The shipped rig with a few keys set to random values (or removed); ``valid``: to
    values of their type inside their range, none removed."""
    text = resources.files("tumourmimic").joinpath("data", "default_rig.toml").read_text()
    for _ in range(draw(st.integers(0, 1 if valid else 3))):
        table = draw(st.sampled_from(sorted(RIG_TABLES)))
        key = draw(st.sampled_from(sorted(keys_of(RIG_TABLES[table]).values(),
                                          key=lambda k: k.name)))
        value = draw(toml_value(key, True) if valid else st.one_of(toml_value(key), st.none()))
        text = _edit(text, table, key.name, value)
    return text


@st.composite
def controller_toml(draw: Any, valid: bool = False) -> str:
    """A shipped controller profile with a few keys set to random values (or removed);
    ``valid``: to values of their type inside their range, none removed."""
    name = draw(st.sampled_from(sorted(cp.PROFILES.values())))
    text = resources.files("tumourmimic").joinpath("data", name).read_text()
    for _ in range(draw(st.integers(0, 1 if valid else 3))):
        table = draw(st.sampled_from(sorted(CONTROLLER_TABLES)))
        cls, sub = CONTROLLER_TABLES[table]
        key = draw(st.sampled_from(sorted(keys_of(cls, sub).values(), key=lambda k: k.name)))
        value = draw(toml_value(key, True) if valid else st.one_of(toml_value(key), st.none()))
        text = _edit(text, table, key.name, value)
    return text


# ----------------------------------------------------------------------------- arguments


@pytest.fixture(scope="module")
def made_inputs(tmp_path_factory) -> dict[str, Path]:
    """Real inputs for the commands that take arguments, made once by the CLI itself: a
    results folder (1 trial of the default motion), a plan (1 s period) and a recording of its first
    desired trajectory on the twin."""
    from click.testing import CliRunner

    root = tmp_path_factory.mktemp("inputs")
    runner = CliRunner()
    steps = {
        "results": ["run", "--trials", "1", "--ilc", "off", "--out", str(root / "results")],
        "plan": ["plan", "--period", "1", "--format", "h5",
                 "--out", str(root / "plan")],
        "recording": ["twin", "play", str(root / "plan"), str(root / "plan" / "desired_001.h5"),
                      "--format", "h5", "--out", str(root / "recording.h5")],
    }
    for name, args in steps.items():
        result = runner.invoke(main, args)
        assert result.exit_code == 0, (name, result.output)
    return {"results": root / "results", "plan": root / "plan",
            "desired": root / "plan" / "desired_001.h5", "recording": root / "recording.h5"}


def _plan_copy(made: dict[str, Path], tmp: Path) -> str:
    # learn keeps its state in the plan folder: every example learns from a fresh copy
    copy = tmp / "plan"
    if not copy.exists():
        shutil.copytree(made["plan"], copy)
    return str(copy)


#: The arguments of the runnable commands that take some: ``f(made_inputs, tmp)``.
ARGUMENTS = {
    ("report",): lambda made, tmp: [str(made["results"])],
    ("learn",): lambda made, tmp: [_plan_copy(made, tmp), str(made["recording"])],
    ("twin", "play"): lambda made, tmp: [str(made["plan"]), str(made["desired"])],
}


# ----------------------------------------------------------------------------- draws

#: Options whose value is a file the command reads: the strategy of its text (argument:
#: only values of their type inside their range).
INPUT_FILES = {"rig_path": rig_toml, "controller_path": controller_toml}
#: Options whose value is a path to write.
OUTPUT_NAMES = {"out_path": ["valves.toml", "v.txt", "rec.h5", "report.pdf"],
                "plot_path": ["p.png", "p.jpg"],
                "export_path": ["m.csv"], "save_learned": ["l.npz"], "out_dir": ["R"]}
#: The output of the plain form of the commands whose ``--out`` is required.
PLAIN_OUT = {("plan",): "P", ("twin", "play"): "rec.mat", ("identify",): "valves.toml"}
#: Other path options: a missing file or a directory.
OTHER_PATHS = {"valves_path", "learned_path", "source"}


@st.composite
def command_args(draw: Any, path: list[str], command: click.Command, tmp: Path,
                 valid: bool = False) -> tuple[list[str], bool]:
    """Arguments for ``command``; the flag: some value was one its click type refuses.

    ``valid``: every value is of the option's type and inside its range (numbers, TOML
    keys), the form a user who read ``--help`` would type; paths other than the input
    files and the outputs keep their defaults.
    """
    runnable = tuple(path) in RUNNABLE
    args: list[str] = []
    refused = False
    params = [p for p in command.params if isinstance(p, click.Option)
              and p.name not in ("help", "version")]
    for param in params:
        name = param.name or ""
        flag = param.opts[-1] if param.opts[-1].startswith("--") else param.opts[0]
        if param.is_flag:
            if draw(st.booleans()):
                args.append(flag)
            continue
        if (not draw(st.integers(0, 3)) == 0 and name not in ("rig_path",)
                and not (runnable and param.required)):
            continue   # most options keep their default; a required one is given
        if name in INPUT_FILES:
            file = tmp / f"{name}.toml"
            file.write_text(draw(INPUT_FILES[name](valid)), encoding="utf-8")
            args += [flag, str(file)]
            continue
        if name in OUTPUT_NAMES:
            args += [flag, str(tmp / draw(st.sampled_from(OUTPUT_NAMES[name])))]
            continue
        if name in OTHER_PATHS or param.type is click.STRING or isinstance(param.type,
                                                                           click.Path):
            if not valid:
                args += [flag, draw(st.sampled_from([str(tmp / "missing.toml"), str(tmp),
                                                     "x"]))]
            continue
        good, bad = valid_value(param), invalid_value(param)
        choices = []
        if name in COST_LIMITS:
            good = st.sampled_from(COST_LIMITS[name][0])
            refusals = COST_LIMITS[name][1]
            bad = st.sampled_from(refusals) if refusals else None
        if good is not None:
            choices.append(good)
        if bad is not None and not valid:
            choices.append(bad.map(lambda v: ("!", v)))
        if not choices:
            continue
        value = draw(st.one_of(*choices))
        if isinstance(value, tuple):
            refused = True
            value = value[1]
        args += [flag, value]
    if not runnable and not refused:
        # an unknown command runs only with a value its click type refuses
        candidates = [p for p in params if invalid_value(p) is not None]
        if not candidates:
            return ["--help"], True
        param = draw(st.sampled_from(candidates))
        flag = param.opts[-1] if param.opts[-1].startswith("--") else param.opts[0]
        args += [flag, draw(invalid_value(param))]
        refused = True
    # the ALWAYS options that were not drawn, with their values
    drawn = {a for a in args if a.startswith("--")}
    fixed: list[str] = []
    for option, value in _option_pairs(ALWAYS.get(tuple(path), [])):
        if option not in drawn:
            fixed += [option] if value is None else [option, value]
    return [*path, *fixed, *args], refused


def _option_pairs(args: list[str]) -> list[tuple[str, str | None]]:
    """``["--a", "1", "--b"]`` as ``[("--a", "1"), ("--b", None)]``."""
    pairs: list[tuple[str, str | None]] = []
    for i, a in enumerate(args):
        if a.startswith("--"):
            nxt = args[i + 1] if i + 1 < len(args) else None
            pairs.append((a, None if nxt is None or nxt.startswith("--") else nxt))
    return pairs


def _reject_constant(name: str) -> None:
    raise ValueError(f"not strict JSON: {name}")


def check_outcome(result: Any, args: list[str], refused: bool) -> None:
    where = f"tumourmimic {' '.join(args)}"
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise AssertionError(f"{where}: raised {result.exception!r}") from result.exception
    assert result.exit_code in (0, 2, 3), (where, result.exit_code, result.output)
    assert "Traceback" not in result.output, (where, result.output)
    if refused and "--help" not in args:
        assert result.exit_code == 2, (where, result.output)
    if result.exit_code == 2:
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("tumourmimic: error: "), (
            where, result.stderr)
    if "--json" in args and result.exit_code in (0, 3) and "--help" not in args:
        json.loads(result.stdout, parse_constant=_reject_constant)


#: A refused value costs a parse, not a run: a command that accepts the value by mistake
#: and starts a server or a long run is failed after this long instead of hanging CI.
REFUSAL_LIMIT_S = 120


@contextlib.contextmanager
def _time_limit(seconds: int, args: list[str]) -> Iterator[None]:
    def expire(signum: int, frame: Any) -> None:
        raise TimeoutError(f"tumourmimic {' '.join(args)}: still running after {seconds} s, "
                           "so the value was accepted instead of refused")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


# ----------------------------------------------------------------------------- tests

FAST = settings(max_examples=12, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])


def _ids(item: tuple[list[str], click.Command]) -> str:
    return " ".join(item[0])


@pytest.mark.parametrize("item", COMMANDS, ids=_ids)
def test_every_command_refuses_bad_option_values_in_one_line(item, cli_runner, tmp_path):
    """Cheap for every command: at least one value its click type refuses."""
    path, command = item
    params = [p for p in command.params if isinstance(p, click.Option)
              and invalid_value(p) is not None]
    if not params:
        pytest.skip(f"{' '.join(path)} has no option with a refusable value")

    @FAST
    @given(data=st.data())
    def check(data: Any) -> None:
        param = data.draw(st.sampled_from(params))
        flag = param.opts[-1] if param.opts[-1].startswith("--") else param.opts[0]
        value = data.draw(invalid_value(param))
        # required arguments get a value, so that the option is what is refused
        needed = [str(tmp_path) for p in command.params
                  if isinstance(p, click.Argument) and p.required]
        args = [*path, *needed, flag, value]
        with _time_limit(REFUSAL_LIMIT_S, args):
            result = cli_runner.invoke(main, args)
        check_outcome(result, args, refused=True)
        assert flag in result.stderr.splitlines()[0]   # names the option typed

    check()


@pytest.mark.slow
@pytest.mark.parametrize("item", [c for c in COMMANDS if tuple(c[0]) in RUNNABLE], ids=_ids)
def test_every_command_with_random_options_and_files(item, cli_runner, tmp_path_factory,
                                                     made_inputs):
    """Random options (valid or not) and random TOML files: exit 0, 2 or 3, strict JSON."""
    path, command = item
    arguments = ARGUMENTS.get(tuple(path))

    @settings(max_examples=6, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(data=st.data())
    def check(data: Any) -> None:
        tmp = tmp_path_factory.mktemp("cli")
        valid = data.draw(st.booleans())
        args, refused = data.draw(command_args(path, command, tmp, valid))
        if arguments is not None:
            args = [*path, *arguments(made_inputs, tmp), *args[len(path):]]
        if "--json" not in args and data.draw(st.booleans()):
            args.append("--json")
        result = cli_runner.invoke(main, args)
        check_outcome(result, args, refused)

    # The plain form first (the command's defaults, its cost limits): it must run, so
    # that the random draws below vary a command that works.
    tmp = tmp_path_factory.mktemp("cli")
    plain = [*path, *(arguments(made_inputs, tmp) if arguments else []),
             *ALWAYS.get(tuple(path), [])]
    if tuple(path) in PLAIN_OUT:
        plain += ["--out", str(tmp / PLAIN_OUT[tuple(path)])]
    if "as_json" in {p.name for p in command.params}:
        plain.append("--json")
    result = cli_runner.invoke(main, plain)
    check_outcome(result, plain, refused=False)
    assert result.exit_code in (0, 3), (plain, result.output)
    check()


def test_toml_edits_reach_the_schema(tmp_path):
    """The TOML strategy really changes keys (else the property test would test little)."""
    text = resources.files("tumourmimic").joinpath("data", "default_rig.toml").read_text()
    edited = _edit(text, "pneumatics", "supply_pressure_gauge_bar", "1e9")
    assert "supply_pressure_gauge_bar = 1e9" in edited
    assert _edit(text, "valves", "dead_zone", None).count("dead_zone =") == 0
    added = _edit(text, "experimental", "force_filter_ms", "1.0")
    assert "[experimental]\nforce_filter_ms = 1.0" in added
