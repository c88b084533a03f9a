"""Can the rig perform a motion? Workspace, velocity and acceleration checks per axis.

Every violation is reported, not only the first: consecutive offending samples on one
axis and of one kind are grouped into an interval with its start and end time, its worst
value and the limit it breaks. The limits are parameters; the defaults are the workspace
the design requires (LR +-10 mm, AP +-10 mm, CC +-20 mm) and provisional speed limits
(60 mm/s and 600 mm/s^2 per axis: about five times the default breathing model's
peaks, and well above any recorded breathing trace) until the rig's own limits replace
them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tumourmimic.errors import InfeasibleMotionError, MotionParameterError
from tumourmimic.motion.trajectory import AXES, MotionSamples

#: Kinds of violation, with the flag entry each is checked on and its unit.
KINDS: dict[str, tuple[int, str]] = {
    "workspace": (0, "mm"),
    "velocity": (1, "mm/s"),
    "acceleration": (2, "mm/s^2"),
}


def _triple(value: Sequence[float], name: str, *, positive: bool = False) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size != 3 or not np.all(np.isfinite(arr)):
        raise MotionParameterError("expected three finite numbers (LR, AP, CC)", source=name)
    if positive and np.any(arr <= 0):
        raise MotionParameterError("limits must be positive", source=name)
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class FeasibilityLimits:
    """What the rig can do, per axis (LR, AP, CC).

    Parameters
    ----------
    workspace_min_mm, workspace_max_mm : (3,) float
        Workspace box, mm. Default LR and AP +-10 mm, CC +-20 mm.
    velocity_mm_s : (3,) float
        Largest absolute velocity, mm/s. Default 60 mm/s.
    acceleration_mm_s2 : (3,) float
        Largest absolute acceleration, mm/s^2. Default 600 mm/s^2.
    """

    workspace_min_mm: tuple[float, float, float] = (-10.0, -10.0, -20.0)
    workspace_max_mm: tuple[float, float, float] = (10.0, 10.0, 20.0)
    velocity_mm_s: tuple[float, float, float] = (60.0, 60.0, 60.0)
    acceleration_mm_s2: tuple[float, float, float] = (600.0, 600.0, 600.0)

    def __post_init__(self) -> None:
        lo = _triple(self.workspace_min_mm, "workspace_min_mm")
        hi = _triple(self.workspace_max_mm, "workspace_max_mm")
        if any(a >= b for a, b in zip(lo, hi, strict=True)):
            raise MotionParameterError(
                "every workspace minimum must lie below its maximum", source="workspace_min_mm"
            )
        object.__setattr__(self, "workspace_min_mm", lo)
        object.__setattr__(self, "workspace_max_mm", hi)
        for name in ("velocity_mm_s", "acceleration_mm_s2"):
            object.__setattr__(self, name, _triple(getattr(self, name), name, positive=True))


@dataclass(frozen=True)
class Violation:
    """One interval during which one axis breaks one limit.

    Attributes
    ----------
    axis : str
        ``"LR"``, ``"AP"`` or ``"CC"``.
    kind : str
        ``"workspace"``, ``"velocity"`` or ``"acceleration"``.
    t_start_s, t_end_s : float
        First and last offending sample, s.
    worst : float
        Most extreme value in the interval (signed), in the kind's unit.
    limit : float
        The bound it breaks (signed: the workspace minimum or maximum, +-the speed
        limit), same unit.
    unit : str
    """

    axis: str
    kind: str
    t_start_s: float
    t_end_s: float
    worst: float
    limit: float
    unit: str

    def __str__(self) -> str:
        when = (
            f"at t = {self.t_start_s:.3f} s"
            if self.t_end_s == self.t_start_s
            else f"from t = {self.t_start_s:.3f} s to {self.t_end_s:.3f} s"
        )
        if self.kind == "workspace":
            side = (
                "above the workspace maximum" if self.limit > 0 else "below the workspace minimum"
            )
            return (
                f"{self.axis} position reaches {self.worst:.4g} mm, {side} "
                f"{self.limit:.4g} mm, {when}"
            )
        return (
            f"{self.axis} {self.kind} reaches {self.worst:.4g} {self.unit}, beyond the limit "
            f"of {abs(self.limit):.4g} {self.unit}, {when}"
        )

    def as_dict(self) -> dict[str, object]:
        """Plain dict for JSON output."""
        return {
            "axis": self.axis,
            "kind": self.kind,
            "t_start_s": self.t_start_s,
            "t_end_s": self.t_end_s,
            "worst": self.worst,
            "limit": self.limit,
            "unit": self.unit,
        }


@dataclass(frozen=True)
class FeasibilityReport:
    """Result of :func:`check_feasibility`.

    Attributes
    ----------
    violations : tuple of Violation
        Sorted by start time, then axis.
    limits : FeasibilityLimits
        The limits checked against.
    """

    violations: tuple[Violation, ...]
    limits: FeasibilityLimits

    @property
    def feasible(self) -> bool:
        """True when no sample breaks any limit."""
        return not self.violations

    @property
    def problems(self) -> list[str]:
        """One readable sentence per violation."""
        return [str(v) for v in self.violations]

    def raise_if_infeasible(self, source: str | None = None) -> None:
        """Raise :class:`InfeasibleMotionError` listing the first violations, if any."""
        if self.violations:
            shown = "; ".join(self.problems[:3])
            more = len(self.violations) - 3
            tail = f"; and {more} more" if more > 0 else ""
            raise InfeasibleMotionError(
                f"{len(self.violations)} limit violation(s): {shown}{tail}", source=source
            )


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (inclusive) indices of the runs of True in a 1-D mask."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return edges[0::2], edges[1::2] - 1


def check_feasibility(
    samples: MotionSamples, limits: FeasibilityLimits | None = None
) -> FeasibilityReport:
    r"""Check sampled motion against a workspace box and speed limits, per axis.

    A sample violates the workspace on axis k when :math:`r_k < r_{\min,k}` or
    :math:`r_k > r_{\max,k}`, the velocity when :math:`|\dot r_k| > v_{\max,k}`, the
    acceleration when :math:`|\ddot r_k| > a_{\max,k}`. Consecutive violating samples of
    the same axis, kind and side form one :class:`Violation`.

    Parameters
    ----------
    samples : MotionSamples
        The motion at the control rate (a coarse grid may step over short excursions).
    limits : FeasibilityLimits, optional
        Default :class:`FeasibilityLimits()`.

    Returns
    -------
    FeasibilityReport
    """
    limits = FeasibilityLimits() if limits is None else limits
    t = samples.t_s
    found: list[Violation] = []
    bounds = {
        "workspace": (np.asarray(limits.workspace_min_mm), np.asarray(limits.workspace_max_mm)),
        "velocity": (-np.asarray(limits.velocity_mm_s), np.asarray(limits.velocity_mm_s)),
        "acceleration": (
            -np.asarray(limits.acceleration_mm_s2),
            np.asarray(limits.acceleration_mm_s2),
        ),
    }
    for kind, (order, unit) in KINDS.items():
        values = samples.flag_mm[order]
        lo, hi = bounds[kind]
        for k, axis in enumerate(AXES):
            column = values[:, k]
            for side_mask, limit, pick in (
                (column > hi[k], hi[k], np.maximum),
                (column < lo[k], lo[k], np.minimum),
            ):
                if not side_mask.any():
                    continue
                starts, ends = _runs(side_mask)
                worst = pick.reduceat(column, starts)
                # reduceat runs to the next start; the stretch between a run's end and the
                # next start is inside the limit, so it cannot be more extreme.
                found.extend(
                    Violation(axis, kind, float(t[s]), float(t[e]), float(w), float(limit), unit)
                    for s, e, w in zip(starts, ends, worst, strict=True)
                )
    found.sort(key=lambda v: (v.t_start_s, AXES.index(v.axis), v.kind))
    return FeasibilityReport(tuple(found), limits)
