"""Click parameter types of the CLI: finite numbers with physical ranges, and triples.

They are click's own :class:`click.FloatRange` and :class:`click.IntRange` (so that help
texts, shell completion and the property tests can read ``min``, ``max``, ``min_open`` and
``max_open``), with two changes: NaN and infinity are refused (click lets NaN through
any range), and a value outside the range is refused with the range in the wording of
the settings files: ``must lie in (0, 1000] Hz, got 2000``.
"""

from __future__ import annotations

import math
from typing import Any

import click

from tumourmimic.io.toml_schema import Key, Range


def _range_text(low: float | None, high: float | None, low_open: bool, high_open: bool,
                unit: str) -> str:
    def text(v: float) -> str:
        return str(v) if isinstance(v, int) else f"{v:g}"

    lo = "-inf" if low is None else text(low)
    hi = "inf" if high is None else text(high)
    text = f"{'(' if low_open or low is None else '['}{lo}, {hi}" \
           f"{')' if high_open or high is None else ']'}"
    return text + (f" {unit}" if unit else "")


class Number(click.FloatRange):
    """A finite float inside ``[min, max]`` (ends open or closed), in ``unit``."""

    name = "number"

    def __init__(self, min: float | None = None, max: float | None = None, *,
                 min_open: bool = False, max_open: bool = False, unit: str = ""):
        super().__init__(min, max, min_open=min_open, max_open=max_open)
        self.unit = unit

    @classmethod
    def of(cls, key: Key, unit: str | None = None, factor: float = 1.0) -> Number:
        """The type of an option that sets the settings-file ``key`` (range stated once).

        ``factor`` converts the key's unit to the option's (1 when they are the same).
        """
        r: Range = key.range  # type: ignore[assignment]
        return cls(r.low * factor, r.high * factor, min_open=r.low_open,
                   max_open=r.high_open, unit=key.unit if unit is None else unit)

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> float:
        if isinstance(value, bool):
            self.fail(f"{value!r} is not a number", param, ctx)
        try:
            v = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(v):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        self._check_range(v, value, param, ctx)
        return v

    def _check_range(self, v: float, value: Any, param: click.Parameter | None,
                     ctx: click.Context | None) -> None:
        low_bad = self.min is not None and (v <= self.min if self.min_open else v < self.min)
        high_bad = self.max is not None and (v >= self.max if self.max_open else v > self.max)
        if low_bad or high_bad:
            self.fail(f"must lie in {self.range_text()}, got {value}", param, ctx)

    def range_text(self) -> str:
        return _range_text(self.min, self.max, self.min_open, self.max_open, self.unit)

    def get_metavar(self, param: click.Parameter, ctx: click.Context | None = None) -> str:
        return "NUMBER"

    def _describe_range(self) -> str:
        # click writes "x<=None" for a range without ends: say nothing there instead
        return "" if self.min is None and self.max is None else super()._describe_range()


class Count(click.IntRange):
    """A whole number inside ``[min, max]``."""

    name = "integer"

    def __init__(self, min: int | None = None, max: int | None = None):
        super().__init__(min, max)

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> int:
        if isinstance(value, int) and not isinstance(value, bool):
            v = value
        else:
            try:
                v = int(str(value).strip())
            except ValueError:
                self.fail(f"{value!r} is not a whole number", param, ctx)
        if (self.min is not None and v < self.min) or (self.max is not None and v > self.max):
            self.fail(f"must lie in {_range_text(self.min, self.max, False, False, '')}, "
                      f"got {value}", param, ctx)
        return v


class Triple(click.ParamType):
    """Three comma-separated finite numbers ``LR,AP,CC`` (e.g. ``2,5,16``), in mm or rad."""

    name = "triple"

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> tuple[float, float, float]:
        if isinstance(value, tuple) and len(value) == 3:
            parts = list(value)
        else:
            parts = str(value).split(",")
        if len(parts) != 3:
            self.fail(f"{value!r}: give three comma-separated numbers LR,AP,CC (e.g. 2,4,12)",
                      param, ctx)
        out = []
        for part in parts:
            try:
                v = float(str(part).strip())
            except ValueError:
                self.fail(f"{value!r}: {str(part).strip()!r} is not a number", param, ctx)
            if not math.isfinite(v):
                self.fail(f"{value!r}: {str(part).strip()!r} is not a finite number", param,
                          ctx)
            out.append(v)
        return (out[0], out[1], out[2])

    def get_metavar(self, param: click.Parameter, ctx: click.Context | None = None) -> str:
        return "LR,AP,CC"


#: Seeds: any whole number a numpy generator accepts.
SEED = Count(0, 2**32 - 1)
