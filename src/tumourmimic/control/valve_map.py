"""Identified valve maps ``m' = f(u, p)`` and their inverses ``u = f^-1(m'_d, p)``.

One map per valve (the six valves differ). Each is a table over a grid of valve inputs
``u_i`` (strictly increasing, in [-1, 1]; denser where the flow changes fast, at the dead
zone) and a uniform grid of chamber pressures ``p_j`` (Pa absolute):

.. math::

    F_{k,j,i} = \\dot m_k(u_i, p_j)\\ \\mathrm{kg/s}, \\qquad
    F_{k,j,i} < F_{k,j,i+1}\\ \\text{(strictly monotone in } u),

with the sign convention of the ports: ``m' > 0`` fills the chamber. Between grid points
the map is bilinear. Because every row is strictly increasing in ``u`` and a convex
combination of two such rows is again strictly increasing, the inverse at a pressure
between two rows is unique: a bisection over ``u_i`` on the interpolated row, then a
linear interpolation inside the bracketing interval. Flows outside the table's range at
that pressure give the nearest end of the input range (saturation).

For the compiled controller the map is packed into one flat float64 array
(:meth:`ValveMap.packed`)::

    [N_u, N_p, u_0 .. u_{N_u-1}, p_0 .. p_{N_p-1}, F (6, N_p, N_u) row-major]

read by :func:`valve_flow` and :func:`valve_inverse` (numba kernels in
:mod:`tumourmimic.control._kernels`).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tumourmimic.control._kernels import (
    valve_flow,
    valve_flow_many,
    valve_inverse,
    valve_inverse_many,
)
from tumourmimic.errors import ControllerParameterError
from tumourmimic.io.atomic import write_text_atomic
from tumourmimic.io.text_files import read_user_text
from tumourmimic.rig.params import N_VALVES, VALVE_NAMES, RigParams, rig_identity

FORMAT = "tumourmimic valve map 1"

__all__ = ["FORMAT", "ValveMap", "check_map_fits_rig", "load_valve_map", "parse_valve_map",
           "valve_flow", "valve_inverse"]

#: How far (relative) the map's pressure grid may fall short of the rig's ambient-to-supply
#: range at either end: the identification grid spans exactly that range.
PRESSURE_RANGE_TOLERANCE = 0.02


@dataclass(frozen=True)
class ValveMap:
    """The identified flow maps of the six valves.

    Attributes
    ----------
    u_grid : ndarray, shape (N_u,)
        Valve inputs, strictly increasing, inside [-1, 1].
    p_grid_pa : ndarray, shape (N_p,), Pa absolute
        Chamber pressures, uniform spacing, strictly increasing.
    flow_kg_s : ndarray, shape (6, N_p, N_u), kg/s
        ``F[k, j, i]`` = mass flow into the chamber of valve ``k`` (order
        :data:`~tumourmimic.rig.params.VALVE_NAMES`) at ``u_i``, ``p_j``; strictly
        increasing along the last axis.
    info : dict
        Provenance (plant, seed, date, fit residuals), written to the file as strings.
    """

    u_grid: np.ndarray
    p_grid_pa: np.ndarray
    flow_kg_s: np.ndarray
    info: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        u = np.ascontiguousarray(self.u_grid, dtype=np.float64)
        p = np.ascontiguousarray(self.p_grid_pa, dtype=np.float64)
        f = np.ascontiguousarray(self.flow_kg_s, dtype=np.float64)
        _check_tables(u, p, f, "valve map")
        for a in (u, p, f):
            a.setflags(write=False)
        object.__setattr__(self, "u_grid", u)
        object.__setattr__(self, "p_grid_pa", p)
        object.__setattr__(self, "flow_kg_s", f)

    # ------------------------------------------------------------------ evaluation
    def packed(self) -> np.ndarray:
        """The flat float64 array read by :func:`valve_flow` and :func:`valve_inverse`."""
        return np.concatenate((
            np.array([self.u_grid.size, self.p_grid_pa.size], dtype=np.float64),
            self.u_grid, self.p_grid_pa, self.flow_kg_s.ravel(),
        ))

    def flow(self, valve: int, u: np.ndarray | float, p_pa: np.ndarray | float) -> np.ndarray:
        """Mass flow ``m' = f_k(u, p)``, kg/s, elementwise over broadcast ``u``, ``p``.

        Parameters
        ----------
        valve : int, 0..5
            Index in the valve vector.
        u : array-like
            Valve input (clipped to the grid).
        p_pa : array-like, Pa absolute
            Chamber pressure (clipped to the grid).
        """
        table = self.packed()
        u_b, p_b = np.broadcast_arrays(np.asarray(u, float), np.asarray(p_pa, float))
        out = np.empty(u_b.shape)
        valve_flow_many(table, valve, u_b.ravel(), p_b.ravel(), out.reshape(-1))
        return out

    def inverse(self, valve: int, mdot_kg_s: np.ndarray | float,
                p_pa: np.ndarray | float) -> np.ndarray:
        """Valve input ``u = f_k^-1(m'_d, p)`` elementwise; saturates at the grid ends.

        Parameters
        ----------
        valve : int, 0..5
        mdot_kg_s : array-like, kg/s
            Desired mass flow into the chamber.
        p_pa : array-like, Pa absolute
        """
        table = self.packed()
        m_b, p_b = np.broadcast_arrays(np.asarray(mdot_kg_s, float), np.asarray(p_pa, float))
        out = np.empty(m_b.shape)
        valve_inverse_many(table, valve, m_b.ravel(), p_b.ravel(), out.reshape(-1))
        return out

    # ------------------------------------------------------------------ file
    def to_toml(self) -> str:
        """The map as TOML text (see :func:`load_valve_map` for the layout)."""
        lines = [
            "# tumourmimic identified valve map: m' = f(u, p), kg/s into the chamber",
            "# (+ fills from supply, - vents), bilinear on the grid, monotone in u.",
            "[valve_map]",
            f'format = "{FORMAT}"',
        ]
        for key, value in sorted(self.info.items()):
            text = str(value).replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ")
            lines.append(f'{_key(key)} = "{text}"')
        lines.append("u = " + _floats(self.u_grid, "{:.6f}"))
        lines.append("p_pa = " + _floats(self.p_grid_pa, "{:.1f}"))
        for k, name in enumerate(VALVE_NAMES):
            lines.append("")
            lines.append(f"[valve.{name}]")
            lines.append("# one row per pressure of p_pa, one column per input of u")
            lines.append("flow_kg_s = [")
            for row in self.flow_kg_s[k]:
                lines.append("  " + _floats(row, "{:.7e}") + ",")
            lines.append("]")
        return "\n".join(lines) + "\n"

    def save(self, path: str | Path) -> None:
        """Write the map as a TOML file, atomically."""
        write_text_atomic(path, self.to_toml())


def _key(key: str) -> str:
    return key if key.replace("_", "").isalnum() else '"' + key + '"'


def _floats(values: np.ndarray, fmt: str) -> str:
    return "[" + ", ".join(fmt.format(float(v)) for v in values) + "]"


def _check_tables(u: np.ndarray, p: np.ndarray, f: np.ndarray, source: str) -> None:
    if u.ndim != 1 or u.size < 3:
        raise ControllerParameterError("u must be a list of at least 3 inputs",
                                       source=f"{source}: u")
    if not np.all(np.isfinite(u)) or np.any(np.diff(u) <= 0) or u[0] < -1 - 1e-12 \
            or u[-1] > 1 + 1e-12:
        raise ControllerParameterError("u must be finite, strictly increasing, inside [-1, 1]",
                                       source=f"{source}: u")
    if p.ndim != 1 or p.size < 2:
        raise ControllerParameterError("p_pa must be a list of at least 2 pressures",
                                       source=f"{source}: p_pa")
    dp = np.diff(p)
    if not np.all(np.isfinite(p)) or np.any(dp <= 0) or p[0] <= 0 \
            or np.max(np.abs(dp - dp[0])) > 1e-6 * abs(dp[0]) + 1e-9:
        raise ControllerParameterError(
            "p_pa must be positive, strictly increasing and uniformly spaced",
            source=f"{source}: p_pa")
    if f.shape != (N_VALVES, p.size, u.size):
        raise ControllerParameterError(
            f"flow tables must have shape ({N_VALVES}, {p.size}, {u.size}), got {f.shape}",
            source=f"{source}: valve")
    for k in range(N_VALVES):
        if not np.all(np.isfinite(f[k])):
            raise ControllerParameterError("flow must be finite",
                                           source=f"{source}: valve.{VALVE_NAMES[k]}")
        bad = np.argwhere(np.diff(f[k], axis=1) <= 0)
        if bad.size:
            j, i = bad[0]
            raise ControllerParameterError(
                f"flow must increase strictly with u (row {j}, between u = {u[i]:g} and "
                f"u = {u[i + 1]:g})", source=f"{source}: valve.{VALVE_NAMES[k]}.flow_kg_s")


def parse_valve_map(text: str, source: str = "<string>") -> ValveMap:
    """Parse a valve map from TOML text.

    Raises
    ------
    ControllerParameterError
        Malformed TOML, a wrong format tag, missing tables or tables that are not
        monotone; ``source`` names the file and the key.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ControllerParameterError(f"not valid TOML: {err}", source=source) from None
    head = doc.get("valve_map")
    if not isinstance(head, dict):
        raise ControllerParameterError("missing table", source=f"{source}: valve_map")
    if head.get("format") != FORMAT:
        raise ControllerParameterError(f'must be "{FORMAT}", got {head.get("format")!r}',
                                       source=f"{source}: valve_map.format")
    try:
        u = np.asarray(head["u"], dtype=np.float64)
        p = np.asarray(head["p_pa"], dtype=np.float64)
    except KeyError as err:
        raise ControllerParameterError("missing key",
                                       source=f"{source}: valve_map.{err.args[0]}") from None
    except (TypeError, ValueError):
        raise ControllerParameterError("u and p_pa must be lists of numbers",
                                       source=f"{source}: valve_map") from None
    valves = doc.get("valve")
    if not isinstance(valves, dict):
        raise ControllerParameterError("missing tables [valve.1A] .. [valve.3B]",
                                       source=f"{source}: valve")
    rows = []
    for name in VALVE_NAMES:
        where = f"{source}: valve.{name}.flow_kg_s"
        tab = valves.get(name)
        if not isinstance(tab, dict) or "flow_kg_s" not in tab:
            raise ControllerParameterError("missing key", source=where)
        try:
            arr = np.asarray(tab["flow_kg_s"], dtype=np.float64)
        except (TypeError, ValueError):
            raise ControllerParameterError("must be a table of numbers (rows of equal length)",
                                           source=where) from None
        if arr.shape != (p.size, u.size):
            raise ControllerParameterError(
                f"must have {p.size} rows of {u.size} numbers, got shape {arr.shape}",
                source=where)
        rows.append(arr)
    flow = np.stack(rows)
    _check_tables(u, p, flow, source)
    info = {k: str(v) for k, v in head.items() if k not in ("format", "u", "p_pa")}
    return ValveMap(u, p, flow, info)


def load_valve_map(path: str | Path) -> ValveMap:
    """Read a valve map TOML file written by :meth:`ValveMap.save`.

    Layout::

        [valve_map]
        format = "tumourmimic valve map 1"
        u = [...]            # N_u valve inputs
        p_pa = [...]         # N_p chamber pressures, Pa absolute, uniform
        [valve.1A]           # ... one table per valve, 1A 1B 2A 2B 3A 3B
        flow_kg_s = [[...], ...]   # N_p rows of N_u flows, kg/s

    Raises
    ------
    ControllerParameterError
        The file is missing, unreadable or not a valid map.
    """
    return parse_valve_map(read_user_text(path, ControllerParameterError), str(path))


def check_map_fits_rig(vmap: ValveMap, rig: RigParams, source: str = "valve map") -> None:
    """Refuse a valve map identified on another rig.

    The map must carry the rig identity (:func:`~tumourmimic.rig.params.rig_identity`) of
    ``rig``, and its pressure grid must span the rig's ambient-to-supply range (within
    :data:`PRESSURE_RANGE_TOLERANCE`). A map from another rig inverts the wrong valves:
    the controller would command flows the valves do not give, so it is an error, not a
    warning.

    Raises
    ------
    ControllerParameterError
        With ``source`` naming the map file and the key that does not fit (the file is
        what the user gave, so the error names it rather than the option).
    """
    p0 = rig.pneumatics.ambient_pressure_pa
    ps = rig.pneumatics.supply_pressure_pa
    lo, hi = float(vmap.p_grid_pa[0]), float(vmap.p_grid_pa[-1])
    tol = PRESSURE_RANGE_TOLERANCE * (ps - p0)
    if lo > p0 + tol or hi < ps - tol:
        raise ControllerParameterError(
            f"its pressure grid {lo / 1e5:.3f}-{hi / 1e5:.3f} bar (absolute) does not span "
            f"the rig's ambient-to-supply range {p0 / 1e5:.3f}-{ps / 1e5:.3f} bar; identify "
            "the valves on this rig (tumourmimic identify)",
            source=f"{source}: valve_map.p_pa")
    stored = vmap.info.get("rig_identity")
    want = rig_identity(rig)
    if stored is None:
        raise ControllerParameterError(
            "carries no rig identity, so it cannot be checked against the rig "
            f"(identity {want}); identify the valves on this rig (tumourmimic identify)",
            source=f"{source}: valve_map.rig_identity")
    if stored != want:
        named = vmap.info.get("nominal_rig")
        of = f" ({named})" if named else ""
        raise ControllerParameterError(
            f"identified on rig {stored}{of}, not on this rig {want} ({rig.name}); identify "
            "the valves on this rig (tumourmimic identify)",
            source=f"{source}: valve_map.rig_identity")
