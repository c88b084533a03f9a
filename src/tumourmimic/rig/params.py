"""Rig parameters: one TOML file loaded into frozen, validated dataclasses.

The file uses user units named in its keys (mm, cm^3, bar gauge, ms ...); the dataclasses
hold SI units only (m, m^2, m^3, kg, Pa, K, s), and their field names end in the unit.
A key given as one number applies to every cylinder (or valve); a list gives one value per
cylinder ``[1, 2, 3]`` or per valve ``[1A, 1B, 2A, 2B, 3A, 3B]``.

Every invalid value raises :class:`~tumourmimic.errors.RigParameterError` whose ``source``
is ``"<file>: <table>.<key>"``. Checks that need the kinematics (does the workspace fit
inside the strokes?) live in :mod:`tumourmimic.rig.kinematics` and are run by
:func:`tumourmimic.rig.load_rig`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from tumourmimic.errors import RigParameterError
from tumourmimic.io.text_files import read_user_text

N_CYLINDERS = 3
N_VALVES = 6
#: Spool models of a valve (:class:`ValveParams`).
SPOOL_MODELS = ("second-order", "first-order")
VALVE_NAMES = ("1A", "1B", "2A", "2B", "3A", "3B")


@dataclass(frozen=True)
class Geometry:
    """Mechanism geometry (see :mod:`tumourmimic.rig.kinematics` for the equations).

    Attributes
    ----------
    rod_length_home_m : float, m
        Pivot-to-mimic distance ``l`` at the home pose.
    lever_arm_m : tuple of 2 float, m
        Crank radius ``r`` of the slider-cranks of cylinders 1 (alpha) and 2 (beta).
    base_distance_m : tuple of 2 float, m
        Pivot to fixed cylinder mount ``a`` of cylinders 1 and 2.
    crank_angle_home_rad : tuple of 2 float, rad
        Crank angle ``gamma0`` at the home pose.
    home_cylinder_position_m : tuple of 3 float, m
        Cylinder positions ``x_C`` at the home pose, from the A-side end.
    """

    rod_length_home_m: float
    lever_arm_m: tuple[float, float]
    base_distance_m: tuple[float, float]
    crank_angle_home_rad: tuple[float, float]
    home_cylinder_position_m: tuple[float, float, float]


@dataclass(frozen=True)
class CylinderParams:
    """One double-acting cylinder with LuGre friction and end stops.

    Mechanics (``docs/MODEL.md`` eq. (4), friction eq. (5))::

        m x'' = A_A p_A - A_B p_B - p_0 (A_A - A_B) - F_fric - F_load - F_stop

    LuGre friction with bristle state ``z``::

        z' = v - sigma0 |v| z / g(v),   g(v) = F_C + (F_S - F_C) exp(-(v/v_s)^2)
        F_fric = sigma0 z + sigma1 z' + sigma2 v
    """

    bore_m: float
    rod_m: float
    stroke_m: float
    dead_volume_a_m3: float
    dead_volume_b_m3: float
    reduced_mass_kg: float
    lugre_sigma0_n_m: float
    lugre_sigma1_n_s_m: float
    lugre_sigma2_n_s_m: float
    coulomb_force_n: float
    static_force_n: float
    stribeck_velocity_m_s: float
    end_stop_stiffness_n_m: float
    end_stop_damping_n_s_m: float

    @property
    def area_a_m2(self) -> float:
        """Piston area on the A (cap) side, ``A_A = pi d^2 / 4``, m^2."""
        return math.pi * self.bore_m**2 / 4.0

    @property
    def area_b_m2(self) -> float:
        """Annulus area on the B (rod) side, ``A_B = pi (d^2 - d_rod^2) / 4``, m^2."""
        return math.pi * (self.bore_m**2 - self.rod_m**2) / 4.0


@dataclass(frozen=True)
class ValveParams:
    """One proportional valve feeding one chamber (ISO 6358 flow).

    ``m' = C(u) rho_0 p_up sqrt(T_0/T_up) psi(p_dn/p_up)`` with
    ``psi = 1`` for ``r <= b`` else ``sqrt(1 - ((r - b)/(1 - b))^2)``.

    The spool (``spool_model``):

    - ``"second-order"``: position-controlled, a velocity loop behind a saturated position
      loop, ``s'' = 2 zeta w_n (sat(k e, v_max) - s')`` with ``e = u - s``,
      ``k = w_n / (2 zeta)``: below the slew limit the standard second-order system of
      natural frequency ``w_n = 2 pi f_n`` (``spool_bandwidth_hz``; at damping 0.7 also
      its -3 dB bandwidth) and damping ``zeta``; the spool speed never exceeds
      ``v_max = 2 / t_stroke`` (``spool_full_stroke_s``: the shortest time from -1 to +1);
    - ``"first-order"``: ``s' = (u - s) / tau`` (``spool_time_constant_s``), no slew limit.
    """

    sonic_conductance_max_m3_s_pa: float
    critical_pressure_ratio: float
    spool_time_constant_s: float
    dead_zone: float
    leakage_fraction: float
    spool_model: str = "second-order"
    spool_bandwidth_hz: float = 100.0
    spool_damping: float = 0.7
    spool_full_stroke_s: float = 3e-3

    @property
    def spool_lag_s(self) -> float:
        """s, the first-order lag with the spool's low-frequency phase.

        ``tau`` for the first-order spool, ``2 zeta / w_n`` for the second-order one.
        """
        if self.spool_model == "first-order":
            return self.spool_time_constant_s
        return 2.0 * self.spool_damping / (2.0 * math.pi * self.spool_bandwidth_hz)

    @property
    def spool_settle_scale_s(self) -> float:
        """s, time scale of the spool's settling after a step (a few of them: settled).

        ``tau`` for the first-order spool; ``1 / (zeta w_n)`` for the second-order one,
        the time constant of its step response's envelope (five of them, 11 ms, also
        cover the slew-limited travel of a full step, 3-5 ms).
        """
        if self.spool_model == "first-order":
            return self.spool_time_constant_s
        return 1.0 / (self.spool_damping * 2.0 * math.pi * self.spool_bandwidth_hz)


@dataclass(frozen=True)
class PneumaticParams:
    """Air supply and thermodynamics; pressures absolute, Pa."""

    supply_pressure_pa: float
    ambient_pressure_pa: float
    supply_temperature_k: float
    gas_constant_j_kg_k: float
    polytropic_exponent: float
    iso6358_reference_density_kg_m3: float
    iso6358_reference_temperature_k: float


@dataclass(frozen=True)
class LoadParams:
    """Gravity on the payload carried at the end effector."""

    payload_mass_kg: float
    gravity_m_s2: float
    gravity_direction: tuple[float, float, float]


@dataclass(frozen=True)
class SensorParams:
    """Sensor resolution and noise (noise values are 1-sigma)."""

    encoder_counts_per_rev: int
    position_noise_m: float
    position_resolution_m: float
    pressure_noise_pa: float
    pressure_resolution_pa: float


@dataclass(frozen=True)
class WorkspaceParams:
    """End-effector workspace box (from the home pose) and motion limits, per axis (LR, AP, CC)."""

    lower_m: tuple[float, float, float]
    upper_m: tuple[float, float, float]
    stroke_margin_m: float
    max_velocity_m_s: tuple[float, float, float]
    max_acceleration_m_s2: tuple[float, float, float]


@dataclass(frozen=True)
class ValveBudget:
    """The valve-duty budget every controller profile must respect.

    Checked by :func:`tumourmimic.report.valve_activity.budget_check`.

    Attributes
    ----------
    hf_rms_max : float, largest RMS of a valve's command above ``hf_cutoff_hz``
    hf_cutoff_hz : float, Hz
    reversals_per_s_max : float, largest number of full supply/exhaust reversals per second
    """

    hf_rms_max: float = 0.15
    hf_cutoff_hz: float = 20.0
    reversals_per_s_max: float = 50.0


@dataclass(frozen=True)
class RigParams:
    """All parameters of one rig; immutable, SI units.

    ``cylinders`` has 3 entries (cylinders 1, 2, 3); ``valves`` has 6 entries in the order
    :data:`VALVE_NAMES` (1A, 1B, 2A, 2B, 3A, 3B).
    """

    name: str
    geometry: Geometry
    cylinders: tuple[CylinderParams, CylinderParams, CylinderParams]
    valves: tuple[ValveParams, ValveParams, ValveParams, ValveParams, ValveParams, ValveParams]
    pneumatics: PneumaticParams
    load: LoadParams
    sensors: SensorParams
    workspace: WorkspaceParams
    source: str = "<default rig>"
    valve_budget: ValveBudget = ValveBudget()

    def valve(self, cylinder: int, chamber: str) -> ValveParams:
        """The valve of ``cylinder`` (0, 1, 2) feeding ``chamber`` ("A" or "B")."""
        return self.valves[2 * cylinder + (0 if chamber == "A" else 1)]


# ----------------------------------------------------------------------------- parsing


class _Table:
    """A TOML table that tracks which keys were used, so unknown keys can be reported."""

    def __init__(self, data: dict[str, Any], name: str, source: str):
        self.data = data
        self.name = name
        self.source = source
        self.used: set[str] = set()

    def where(self, key: str) -> str:
        return f"{self.source}: {self.name}.{key}" if self.name else f"{self.source}: {key}"

    def raw(self, key: str) -> Any:
        if key not in self.data:
            raise RigParameterError("missing key", source=self.where(key))
        self.used.add(key)
        return self.data[key]

    def number(self, key: str, *, low: float | None = None, high: float | None = None,
               low_open: bool = True, what: str = "") -> float:
        return _check_number(self.raw(key), self.where(key), low, high, low_open, what)

    def numbers(self, key: str, n: int, *, low: float | None = None, high: float | None = None,
                low_open: bool = True, what: str = "") -> tuple[float, ...]:
        value = self.raw(key)
        if not isinstance(value, list):
            value = [value] * n
        if len(value) != n:
            raise RigParameterError(
                f"expected one number or a list of {n}, got a list of {len(value)}",
                source=self.where(key),
            )
        return tuple(
            _check_number(v, f"{self.where(key)}[{i}]", low, high, low_open, what)
            for i, v in enumerate(value)
        )

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise RigParameterError(
                f"unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(self.used))}",
                source=self.where(unknown[0]),
            )


def _check_number(value: Any, where: str, low: float | None, high: float | None,
                  low_open: bool, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RigParameterError(f"expected a number, got {value!r}", source=where)
    v = float(value)
    if not math.isfinite(v):
        raise RigParameterError(f"expected a finite number, got {value!r}", source=where)
    if low is not None and (v <= low if low_open else v < low):
        op = ">" if low_open else ">="
        raise RigParameterError(f"must be {op} {low:g}{what}, got {v:g}", source=where)
    if high is not None and v > high:
        raise RigParameterError(f"must be <= {high:g}{what}, got {v:g}", source=where)
    return v


def _table(doc: dict[str, Any], name: str, source: str) -> _Table:
    if name not in doc:
        raise RigParameterError("missing table", source=f"{source}: [{name}]")
    if not isinstance(doc[name], dict):
        raise RigParameterError("expected a table", source=f"{source}: [{name}]")
    return _Table(doc[name], name, source)


def _parse(doc: dict[str, Any], source: str) -> RigParams:
    top = _Table(doc, "", source)
    name = top.raw("name")
    if not isinstance(name, str):
        raise RigParameterError("expected a string", source=top.where("name"))
    for key in ("geometry", "cylinders", "valves", "pneumatics", "load", "sensors", "workspace",
                "valve_budget"):
        top.used.add(key)
    top.finish()
    mm = 1e-3

    g = _table(doc, "geometry", source)
    geometry = Geometry(
        rod_length_home_m=g.number("rod_length_home_mm", low=0) * mm,
        lever_arm_m=tuple(v * mm for v in g.numbers("lever_arm_mm", 2, low=0)),  # type: ignore[arg-type]
        base_distance_m=tuple(v * mm for v in g.numbers("base_distance_mm", 2, low=0)),  # type: ignore[arg-type]
        crank_angle_home_rad=g.numbers("crank_angle_home_rad", 2, low=0, high=math.pi),  # type: ignore[arg-type]
        home_cylinder_position_m=tuple(  # type: ignore[arg-type]
            v * mm for v in g.numbers("home_cylinder_position_mm", 3, low=0)
        ),
    )
    g.finish()

    c = _table(doc, "cylinders", source)
    n = N_CYLINDERS
    bore = c.numbers("bore_mm", n, low=0)
    rod = c.numbers("rod_mm", n, low=0, low_open=False)
    for i in range(n):
        if rod[i] >= bore[i]:
            raise RigParameterError(
                f"rod diameter {rod[i]:g} mm must be smaller than the bore {bore[i]:g} mm",
                source=c.where("rod_mm") + f"[{i}]",
            )
    stroke = c.numbers("stroke_mm", n, low=0)
    dead_a = c.numbers("dead_volume_a_cm3", n, low=0)
    dead_b = c.numbers("dead_volume_b_cm3", n, low=0)
    mass = c.numbers("reduced_mass_kg", n, low=0)
    s0 = c.numbers("lugre_sigma0_n_m", n, low=0)
    s1 = c.numbers("lugre_sigma1_n_s_m", n, low=0, low_open=False)
    s2 = c.numbers("lugre_sigma2_n_s_m", n, low=0, low_open=False)
    fc = c.numbers("coulomb_force_n", n, low=0, low_open=False)
    fs = c.numbers("static_force_n", n, low=0, low_open=False)
    for i in range(n):
        if fs[i] < fc[i]:
            raise RigParameterError(
                f"static force {fs[i]:g} N must be >= the Coulomb force {fc[i]:g} N",
                source=c.where("static_force_n") + f"[{i}]",
            )
    vs = c.numbers("stribeck_velocity_mm_s", n, low=0)
    k_stop = c.numbers("end_stop_stiffness_n_m", n, low=0)
    d_stop = c.numbers("end_stop_damping_n_s_m", n, low=0, low_open=False)
    c.finish()
    cylinders = tuple(
        CylinderParams(
            bore_m=bore[i] * mm, rod_m=rod[i] * mm, stroke_m=stroke[i] * mm,
            dead_volume_a_m3=dead_a[i] * 1e-6, dead_volume_b_m3=dead_b[i] * 1e-6,
            reduced_mass_kg=mass[i], lugre_sigma0_n_m=s0[i], lugre_sigma1_n_s_m=s1[i],
            lugre_sigma2_n_s_m=s2[i], coulomb_force_n=fc[i], static_force_n=fs[i],
            stribeck_velocity_m_s=vs[i] * mm, end_stop_stiffness_n_m=k_stop[i],
            end_stop_damping_n_s_m=d_stop[i],
        )
        for i in range(n)
    )
    for i in range(n):
        home = geometry.home_cylinder_position_m[i]
        if home >= cylinders[i].stroke_m:
            raise RigParameterError(
                f"home position {home / mm:g} mm of cylinder {i + 1} lies outside its stroke "
                f"{cylinders[i].stroke_m / mm:g} mm",
                source=g.where("home_cylinder_position_mm") + f"[{i}]",
            )

    v = _table(doc, "valves", source)
    m = N_VALVES
    cmax = v.numbers("sonic_conductance_max_m3_s_pa", m, low=0)
    b = v.numbers("critical_pressure_ratio", m, low=0, high=0.999)
    tau = v.numbers("spool_time_constant_ms", m, low=0)
    model = v.raw("spool_model") if "spool_model" in v.data else "second-order"
    v.used.add("spool_model")
    if model not in SPOOL_MODELS:
        raise RigParameterError(f"expected one of {', '.join(SPOOL_MODELS)}, got {model!r}",
                                source=v.where("spool_model"))
    optional = {"spool_bandwidth_hz": 100.0, "spool_damping": 0.7, "spool_full_stroke_ms": 3.0}
    for key, default in optional.items():
        if key not in v.data:
            v.data = {**v.data, key: default}
    f_n = v.numbers("spool_bandwidth_hz", m, low=0, high=2000.0)
    zeta = v.numbers("spool_damping", m, low=0.2, high=2.0, low_open=False)
    stroke_t = v.numbers("spool_full_stroke_ms", m, low=0, high=100.0)
    dz = v.numbers("dead_zone", m, low=0, high=0.5, low_open=False)
    leak = v.numbers("leakage_fraction", m, low=0, high=0.1, low_open=False)
    v.finish()
    valves = tuple(
        ValveParams(
            sonic_conductance_max_m3_s_pa=cmax[k], critical_pressure_ratio=b[k],
            spool_time_constant_s=tau[k] * 1e-3, dead_zone=dz[k], leakage_fraction=leak[k],
            spool_model=model, spool_bandwidth_hz=f_n[k], spool_damping=zeta[k],
            spool_full_stroke_s=stroke_t[k] * 1e-3,
        )
        for k in range(m)
    )

    p = _table(doc, "pneumatics", source)
    ambient = p.number("ambient_pressure_pa", low=0)
    supply_gauge = p.number("supply_pressure_gauge_bar", low=0, what=" bar (supply above ambient)")
    pneumatics = PneumaticParams(
        supply_pressure_pa=ambient + supply_gauge * 1e5,
        ambient_pressure_pa=ambient,
        supply_temperature_k=p.number("supply_temperature_k", low=0),
        gas_constant_j_kg_k=p.number("gas_constant_j_kg_k", low=0),
        polytropic_exponent=p.number("polytropic_exponent", low=1.0, high=1.4, low_open=False),
        iso6358_reference_density_kg_m3=p.number("iso6358_reference_density_kg_m3", low=0),
        iso6358_reference_temperature_k=p.number("iso6358_reference_temperature_k", low=0),
    )
    p.finish()

    ld = _table(doc, "load", source)
    direction = ld.numbers("gravity_direction", 3)
    norm = math.sqrt(sum(d * d for d in direction))
    if not 0.999 < norm < 1.001:
        raise RigParameterError(
            f"must be a unit vector, has length {norm:g}", source=ld.where("gravity_direction")
        )
    load = LoadParams(
        payload_mass_kg=ld.number("payload_mass_kg", low=0, low_open=False),
        gravity_m_s2=ld.number("gravity_m_s2", low=0, low_open=False),
        gravity_direction=direction,  # type: ignore[arg-type]
    )
    ld.finish()

    s = _table(doc, "sensors", source)
    counts = s.number("encoder_counts_per_rev", low=0)
    if counts != int(counts):
        raise RigParameterError(f"must be a whole number, got {counts:g}",
                                source=s.where("encoder_counts_per_rev"))
    sensors = SensorParams(
        encoder_counts_per_rev=int(counts),
        position_noise_m=s.number("position_noise_um", low=0, low_open=False) * 1e-6,
        position_resolution_m=s.number("position_resolution_um", low=0, low_open=False) * 1e-6,
        pressure_noise_pa=s.number("pressure_noise_kpa", low=0, low_open=False) * 1e3,
        pressure_resolution_pa=s.number("pressure_resolution_pa", low=0, low_open=False),
    )
    s.finish()

    w = _table(doc, "workspace", source)
    box = []
    for key in ("lr_mm", "ap_mm", "cc_mm"):
        lo, hi = w.numbers(key, 2)
        if not lo < 0.0 < hi:
            raise RigParameterError(
                f"must be [lower, upper] with lower < 0 < upper (the home pose inside), "
                f"got [{lo:g}, {hi:g}]",
                source=w.where(key),
            )
        box.append((lo * mm, hi * mm))
    workspace = WorkspaceParams(
        lower_m=tuple(b_[0] for b_ in box),  # type: ignore[arg-type]
        upper_m=tuple(b_[1] for b_ in box),  # type: ignore[arg-type]
        stroke_margin_m=w.number("stroke_margin_mm", low=0, low_open=False) * mm,
        max_velocity_m_s=tuple(x * mm for x in w.numbers("max_velocity_mm_s", 3, low=0)),  # type: ignore[arg-type]
        max_acceleration_m_s2=tuple(  # type: ignore[arg-type]
            x * mm for x in w.numbers("max_acceleration_mm_s2", 3, low=0)
        ),
    )
    w.finish()

    budget = ValveBudget()
    if "valve_budget" in doc:
        b = _table(doc, "valve_budget", source)
        budget = ValveBudget(hf_rms_max=b.number("hf_rms_max", low=0, high=0.15),
                             hf_cutoff_hz=b.number("hf_cutoff_hz", low=0, high=20.0),
                             reversals_per_s_max=b.number("reversals_per_s_max", low=0,
                                                          high=50.0))
        b.finish()
    return RigParams(
        name=name, geometry=geometry, cylinders=cylinders, valves=valves,  # type: ignore[arg-type]
        pneumatics=pneumatics, load=load, sensors=sensors, workspace=workspace, source=source,
        valve_budget=budget,
    )


def parse_rig_toml(text: str, source: str = "<string>") -> RigParams:
    """Parse rig parameters from TOML text (no kinematic checks; see :func:`load_rig`).

    Raises
    ------
    RigParameterError
        Malformed TOML, a missing or unknown key, or a value outside what is allowed;
        ``source`` names the file and the key.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise RigParameterError(f"not valid TOML: {err}", source=source) from None
    return _parse(doc, source)


def read_rig_file(path: str | Path | None = None) -> RigParams:
    """Read a rig TOML file, or the default rig shipped with the package when ``path`` is None."""
    if path is None:
        text = resources.files("tumourmimic").joinpath("data", "default_rig.toml").read_text()
        return parse_rig_toml(text, "<default rig>")
    return parse_rig_toml(read_user_text(path, RigParameterError), str(path))
