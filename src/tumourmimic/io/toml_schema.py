"""One schema for the settings TOML files (the rig, the controller): keys, units, ranges.

Every setting is declared once, on the field of the frozen dataclass that holds it in SI
units::

    bore_m: float = setting(number("bore_mm", 0, 320, "mm", 1e-3, bounds="(]"))

The :class:`Key` names the file's key, its unit, the factor to SI, its physical range (in
the file's unit) and its default (``REQUIRED`` when the file must give it). A parser
builds the dataclass from a TOML table with :meth:`SettingsFile.build` (one instance) or
:meth:`SettingsFile.build_each` (one instance per cylinder or valve, where each key is one
value for all or a list of one per instance). Every mistake raises the file's error type
with one wording; its ``source`` is ``"<file>: <table>.<key>[index]"`` and its ``line``
the line of the key in the file, where it can be found.

Adding a setting is one line: a field with its :func:`setting`.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, TypeVar

from tumourmimic.errors import TumourMimicError


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: Default of a key the file must give.
REQUIRED: Any = _Required()

#: Metadata key of a dataclass field that carries its :class:`Key`.
_SCHEMA = "toml_key"


@dataclass(frozen=True)
class Range:
    """An interval ``low .. high`` with open or closed ends, in the file's unit."""

    low: float
    high: float
    low_open: bool = False
    high_open: bool = False

    def __contains__(self, value: float) -> bool:
        above = value > self.low if self.low_open else value >= self.low
        below = value < self.high if self.high_open else value <= self.high
        return above and below

    def __str__(self) -> str:
        return (f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}"
                f"{')' if self.high_open else ']'}")

    def scaled(self, factor: float) -> Range:
        """The same interval in another unit (``factor`` > 0)."""
        return Range(self.low * factor, self.high * factor, self.low_open, self.high_open)


@dataclass(frozen=True)
class Key:
    """One key of a settings file.

    Attributes
    ----------
    name : str
        The key in the file (its unit in its name, e.g. ``bore_mm``).
    kind : type
        ``float``, ``int`` (a whole number), ``bool`` or ``str`` (one of ``choices``).
    range : Range or None
        Physical range of a number, in the file's unit.
    unit : str
        The file's unit, for messages.
    scale : float
        SI value = file value * ``scale``.
    count : int or None
        None: one value. ``n``: one value for all, or a list of ``n``; the field holds a
        tuple of ``n`` (or, with ``collapse``, the one value when all ``n`` are equal).
    collapse : bool
        See ``count``: a per-cylinder setting that is one value when all are equal.
    default : any
        Value (file units) when the file leaves the key out; :data:`REQUIRED`: it must not.
    choices : tuple of str
        The allowed strings of a ``str`` key.
    to_si : callable, optional
        ``to_si(value, table)``: the SI value from the file value and the raw table, for a
        conversion that is not a factor (a gauge pressure made absolute).
    cylinders : bool
        A list of distinct cylinder numbers ``1..count`` (held 0-based, sorted).
    """

    name: str
    kind: type = float
    range: Range | None = None
    unit: str = ""
    scale: float = 1.0
    count: int | None = None
    collapse: bool = False
    default: Any = REQUIRED
    choices: tuple[str, ...] = ()
    to_si: Callable[[Any, dict[str, Any]], Any] | None = None
    cylinders: bool = False

    @property
    def required(self) -> bool:
        return self.default is REQUIRED

    def describe(self) -> str:
        """What the key allows, e.g. ``a number in (0, 10] bar``."""
        if self.cylinders:
            return f"a list of distinct cylinder numbers 1-{self.count}"
        if self.kind is bool:
            what = "true or false"
        elif self.kind is str:
            what = "one of " + ", ".join(repr(c) for c in self.choices)
        else:
            what = "a whole number" if self.kind is int else "a number"
            if self.range is not None:
                what += f" in {self.range}"
            if self.unit:
                what += f" {self.unit}"
        if self.count is not None:
            what += f" (or a list of {self.count})"
        return what


def _bounds(text: str) -> tuple[bool, bool]:
    if text not in ("[]", "(]", "[)", "()"):
        raise ValueError(f"bounds must be one of [], (], [), (), got {text!r}")
    return text[0] == "(", text[1] == ")"


def number(name: str, low: float, high: float, unit: str = "", scale: float = 1.0, *,
           bounds: str = "[]", count: int | None = None, collapse: bool = False,
           default: Any = REQUIRED, to_si: Callable[[Any, dict[str, Any]], Any] | None = None
           ) -> Key:
    """A number key with its physical range ``low .. high`` in ``unit`` (the file's)."""
    lo_open, hi_open = _bounds(bounds)
    return Key(name, float, Range(low, high, lo_open, hi_open), unit, scale, count, collapse,
               default, to_si=to_si)


def integer(name: str, low: int, high: int, unit: str = "", *, default: Any = REQUIRED) -> Key:
    """A whole-number key in ``[low, high]``."""
    return Key(name, int, Range(low, high), unit, default=default)


def flag(name: str, *, default: Any = REQUIRED) -> Key:
    """A true/false key."""
    return Key(name, bool, default=default)


def choice(name: str, choices: tuple[str, ...], *, default: Any = REQUIRED,
           count: int | None = None, collapse: bool = False) -> Key:
    """A key whose value is one of ``choices``."""
    return Key(name, str, count=count, collapse=collapse, default=default, choices=choices)


def cylinder_list(name: str, n: int, *, default: Any = REQUIRED) -> Key:
    """A list of distinct cylinder numbers ``1..n`` (the file's numbering)."""
    return Key(name, int, count=n, default=default, cylinders=True)


def setting(key: Key, *, table: str | None = None, code_default: bool = False) -> Any:
    """A dataclass field declared by ``key`` (no dataclass default: the schema holds it).

    ``table`` names another table of the file the key lives in (``"experimental"``);
    by default it is the table the dataclass is built from. ``code_default``: the
    dataclass field takes the key's default too (in SI), so that code may leave it out
    (only for trailing fields, as dataclasses require).
    """
    meta = {_SCHEMA: key, _TABLE: table}
    if (code_default and key.default is not REQUIRED and key.count is None
            and key.to_si is None and not key.cylinders):
        # the dataclass takes the same default (in SI), so that code may leave it out
        default = key.default * key.scale if key.kind is float else key.default
        return field(default=default, metadata=meta)
    return field(metadata=meta)


_TABLE = "toml_table"


def keys_of(cls: type, table: str | None = None, *, every: bool = False) -> dict[str, Key]:
    """``{field name: Key}`` of a dataclass declared with :func:`setting`.

    The keys of the dataclass's own table (``table`` None), of the table ``table``, or
    (``every``) all of them.
    """
    return {f.name: f.metadata[_SCHEMA] for f in fields(cls) if _SCHEMA in f.metadata
            and (every or f.metadata[_TABLE] == table)}


def key_of(cls: type, field_name: str) -> Key:
    """The :class:`Key` that declares ``field_name`` of ``cls``."""
    return keys_of(cls, every=True)[field_name]


class SettingsFile:
    """A parsed settings TOML file whose tables are built into dataclasses.

    Parameters
    ----------
    text : str
        The file's text.
    source : str
        The file name for messages.
    error : type
        The :class:`~tumourmimic.errors.TumourMimicError` subclass raised.
    """

    def __init__(self, text: str, source: str, error: type[TumourMimicError]):
        self.text = text
        self.source = source
        self.error = error
        try:
            self.doc: dict[str, Any] = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise error(f"not valid TOML: {err}", source=source) from None
        self._lines: dict[tuple[str, str], int] | None = None
        #: ``{key: advice}`` given for an unknown key (a key of another table).
        self.hints: dict[str, str] = {}

    # ---------------------------------------------------------------- where and errors

    def line_of(self, table: str, key: str | None = None) -> int | None:
        """1-based line of ``key`` in ``[table]`` (of the table header when key is None)."""
        if self._lines is None:
            self._lines = {}
            current = ""
            header = re.compile(r"^\s*\[\s*([A-Za-z0-9_.-]+)\s*\]")
            assign = re.compile(r"^\s*([A-Za-z0-9_-]+)\s*=")
            for n, line in enumerate(self.text.splitlines(), start=1):
                if m := header.match(line):
                    current = m.group(1)
                    self._lines.setdefault((current, ""), n)
                elif m := assign.match(line):
                    self._lines.setdefault((current, m.group(1)), n)
        return self._lines.get((table, key or ""))

    def fail(self, message: str, table: str, key: str | None = None,
             index: int | None = None) -> TumourMimicError:
        """The error to raise for ``table.key[index]`` (not raised here)."""
        if key is None:
            where = f"[{table}]"
        else:
            where = f"{table}.{key}" if table else key
            if index is not None:
                where += f"[{index}]"
        return self.error(message, source=f"{self.source}: {where}",
                          line=self.line_of(table, key))

    # ---------------------------------------------------------------- tables

    def table(self, name: str) -> dict[str, Any]:
        """The raw table ``[name]``; a missing table or a non-table is an error."""
        if name not in self.doc:
            raise self.error("missing table", source=f"{self.source}: [{name}]")
        value = self.doc[name]
        if not isinstance(value, dict):
            raise self.fail("must be a table", name)
        return value

    def optional_table(self, name: str) -> dict[str, Any]:
        """The raw table ``[name]``, or an empty one when the file has none."""
        return self.table(name) if name in self.doc else {}

    def refuse_unknown(self, table: str, raw: dict[str, Any], allowed: set[str],
                       hints: dict[str, str] | None = None) -> None:
        """Refuse any key of ``raw`` not in ``allowed`` (``hints``: key -> advice)."""
        unknown = sorted(set(raw) - allowed)
        if unknown:
            key = unknown[0]
            hint = (hints or {}).get(key)
            message = (f"unknown key; {hint}" if hint else
                       f"unknown key; allowed: {', '.join(sorted(allowed))}")
            raise self.fail(message, table, key)

    def values(self, cls: type, table: str, raw: dict[str, Any] | None = None, *,
               each: int | None = None) -> dict[str, Any]:
        """``{field: SI value}`` of the fields of ``cls`` read from ``[table]``.

        With ``each = n`` every key is one value or a list of ``n`` and the values are
        tuples of ``n``. Unknown keys are refused.
        """
        raw = self.table(table) if raw is None else raw
        keys = keys_of(cls)
        self.refuse_unknown(table, raw, {k.name for k in keys.values()}, self.hints)
        out = {name: self.value(key, table, raw, each=each) for name, key in keys.items()}
        others = {f.metadata[_TABLE] for f in fields(cls)
                  if _SCHEMA in f.metadata and f.metadata[_TABLE] is not None}
        for other in sorted(others):
            other_raw = self.optional_table(other)
            other_keys = keys_of(cls, other)
            self.refuse_unknown(other, other_raw, {k.name for k in other_keys.values()})
            out.update({name: self.value(key, other, other_raw, each=each)
                        for name, key in other_keys.items()})
        return out

    def build(self, cls: type, table: str, raw: dict[str, Any] | None = None,
              **extra: Any) -> Any:
        """An instance of ``cls`` from ``[table]`` (``extra``: fields not in the file)."""
        return cls(**self.values(cls, table, raw), **extra)

    def build_each(self, cls: type, table: str, n: int) -> tuple[Any, ...]:
        """``n`` instances of ``cls`` (one per cylinder or valve) from ``[table]``."""
        v = self.values(cls, table, each=n)
        return tuple(cls(**{name: vals[i] for name, vals in v.items()}) for i in range(n))

    # ---------------------------------------------------------------- one key

    def value(self, key: Key, table: str, raw: dict[str, Any], *,
              each: int | None = None) -> Any:
        """The SI value of ``key`` in ``raw`` (the default when absent and allowed)."""
        if key.name not in raw:
            if key.required:
                raise self.fail(f"missing key; expected {key.describe()}", table, key.name)
            value = key.default
        else:
            value = raw[key.name]
        if key.cylinders:
            return self._cylinders(key, table, value)
        count = each if each is not None else key.count
        if count is None:
            return self._convert(key, self._scalar(key, table, value, None), raw)
        if not isinstance(value, list):
            # One value for all: checked (and named in an error) once, without an index.
            one = self._convert(key, self._scalar(key, table, value, None), raw)
            return one if key.collapse else (one,) * count
        if len(value) != count:
            per = {3: " (one per cylinder)", 6: " (one per valve)"}.get(count, "")
            raise self.fail(f"needs one value or a list of {count}{per}, got a list of "
                            f"{len(value)}", table, key.name)
        out = tuple(self._convert(key, self._scalar(key, table, v, i), raw)
                    for i, v in enumerate(value))
        if key.collapse and all(v == out[0] for v in out):
            return out[0]
        return out

    def _convert(self, key: Key, value: Any, raw: dict[str, Any]) -> Any:
        if key.to_si is not None:
            return key.to_si(value, raw)
        if key.kind is float and key.scale != 1.0:
            return value * key.scale
        return value

    def _scalar(self, key: Key, table: str, value: Any, index: int | None) -> Any:
        def bad(message: str) -> TumourMimicError:
            return self.fail(message, table, key.name, index)

        if key.kind is bool:
            if not isinstance(value, bool):
                raise bad(f"must be true or false, got {value!r}")
            return value
        if key.kind is str:
            if value not in key.choices:
                raise bad(f"must be {key.describe().split(' (or')[0]}, got {value!r}")
            return str(value)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise bad(f"must be {key.describe().split(' (or')[0]}, got {value!r}")
        v = float(value)
        if not math.isfinite(v):
            raise bad(f"must be a finite number, got {value!r}")
        if key.kind is int and v != int(v):
            raise bad(f"must be a whole number, got {v:g}")
        if key.range is not None and v not in key.range:
            unit = f" {key.unit}" if key.unit else ""
            raise bad(f"must lie in {key.range}{unit}, got {v:g}")
        return int(v) if key.kind is int else v

    def _cylinders(self, key: Key, table: str, value: Any) -> tuple[int, ...]:
        n = key.count or 0
        if (not isinstance(value, list) or len(set(value)) != len(value)
                or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= n
                           for v in value)):
            raise self.fail(f"must be {key.describe()}, got {value!r}", table, key.name)
        return tuple(sorted(v - 1 for v in value))


_T = TypeVar("_T")


def parse_settings(text: str, source: str, error: type[TumourMimicError],
                   build: Callable[[SettingsFile], _T]) -> _T:
    """Parse the text of a settings file into the object ``build`` makes of its tables.

    ``text``, ``source`` and ``error`` are those of :class:`SettingsFile`; ``build`` makes
    the object from the :class:`SettingsFile` (the file's own schema).

    Raises
    ------
    error
        Malformed TOML, a missing or unknown key, or a value outside what is allowed;
        ``source`` names the file and the key.
    """
    return build(SettingsFile(text, source, error))


def check_si(obj: Any, table: str, source: str, error: type[TumourMimicError],
             keys: dict[str, Key] | None = None) -> None:
    """Check the SI values of a settings dataclass (one changed in code) against its ranges.

    ``keys`` (default: every key of the dataclass) are the fields to check. The error's
    ``source`` is ``"<source>: <table>.<key>"`` and its ``parameter`` the field name, so
    that a caller (the CLI) can name the option that set it.
    """
    for name, key in (keys_of(type(obj), every=True) if keys is None else keys).items():
        if key.kind is not float or key.range is None or key.to_si is not None:
            continue
        value = getattr(obj, name)
        values = value if isinstance(value, tuple) else (value,)
        si = key.range.scaled(key.scale)
        for v in values:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise error(f"must be a finite number, got {v!r}",
                            source=f"{source}: {table}.{key.name}", parameter=name)
            if v not in si:
                unit = f" {key.unit}" if key.unit else ""
                raise error(f"must lie in {key.range}{unit}, got {v / key.scale:g}",
                            source=f"{source}: {table}.{key.name}", parameter=name)
