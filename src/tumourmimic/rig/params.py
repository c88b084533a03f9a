"""Rig parameters: one TOML file loaded into frozen, validated dataclasses.

The file uses user units named in its keys (mm, cm^3, bar gauge, ms ...); the dataclasses
hold SI units only (m, m^2, m^3, kg, Pa, K, s), and their field names end in the unit.
A key given as one number applies to every cylinder (or valve); a list gives one value per
cylinder ``[1, 2, 3]`` or per valve ``[1A, 1B, 2A, 2B, 3A, 3B]``.

Every key, its unit, its physical range and its default are declared once, on the field
that holds it (:mod:`tumourmimic.io.toml_schema`). Every invalid value raises
:class:`~tumourmimic.errors.RigParameterError` whose ``source`` is
``"<file>: <table>.<key>"`` and whose ``line`` is the key's line in the file. Checks
that need the kinematics (does the workspace fit inside the strokes?) live in
:mod:`tumourmimic.rig.kinematics` and are run by :func:`tumourmimic.rig.load_rig`.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from tumourmimic.errors import RigParameterError
from tumourmimic.io.text_files import read_user_text, shipped_text
from tumourmimic.io.toml_schema import (
    SettingsFile,
    choice,
    integer,
    number,
    parse_settings,
    setting,
)

N_CYLINDERS = 3
N_VALVES = 6
#: Spool models of a valve (:class:`ValveParams`).
SPOOL_MODELS = ("second-order", "first-order")
VALVE_NAMES = ("1A", "1B", "2A", "2B", "3A", "3B")


_MM = 1e-3
_PI = math.pi


def _absolute_supply(gauge_bar: float, table: dict[str, Any]) -> float:
    # The file gives the supply above ambient; the dataclass holds it absolute.
    return float(table["ambient_pressure_pa"]) + gauge_bar * 1e5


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

    rod_length_home_m: float = setting(number("rod_length_home_mm", 0, 1000, "mm", _MM,
                                              bounds="(]"))
    lever_arm_m: tuple[float, float] = setting(number("lever_arm_mm", 0, 1000, "mm", _MM,
                                                      bounds="(]", count=2))
    base_distance_m: tuple[float, float] = setting(number("base_distance_mm", 0, 1000, "mm",
                                                          _MM, bounds="(]", count=2))
    crank_angle_home_rad: tuple[float, float] = setting(number(
        "crank_angle_home_rad", 0, _PI, "rad", bounds="(]", count=2))
    home_cylinder_position_m: tuple[float, float, float] = setting(number(
        "home_cylinder_position_mm", 0, 2000, "mm", _MM, bounds="(]", count=3))


@dataclass(frozen=True)
class CylinderParams:
    """One double-acting cylinder with LuGre friction and end stops.

    Mechanics (``docs/MODEL.md`` eq. (4), friction eq. (5))::

        m x'' = A_A p_A - A_B p_B - p_0 (A_A - A_B) - F_fric - F_load - F_stop

    LuGre friction with bristle state ``z``::

        z' = v - sigma0 |v| z / g(v),   g(v) = F_C + (F_S - F_C) exp(-(v/v_s)^2)
        F_fric = sigma0 z + sigma1 z' + sigma2 v

    In the file each key is one value for all three cylinders or a list ``[1, 2, 3]``.
    """

    bore_m: float = setting(number("bore_mm", 0, 320, "mm", _MM, bounds="(]"))
    rod_m: float = setting(number("rod_mm", 0, 320, "mm", _MM))
    stroke_m: float = setting(number("stroke_mm", 0, 2000, "mm", _MM, bounds="(]"))
    dead_volume_a_m3: float = setting(number("dead_volume_a_cm3", 0, 1000, "cm^3", 1e-6,
                                             bounds="(]"))
    dead_volume_b_m3: float = setting(number("dead_volume_b_cm3", 0, 1000, "cm^3", 1e-6,
                                             bounds="(]"))
    reduced_mass_kg: float = setting(number("reduced_mass_kg", 0, 100, "kg", bounds="(]"))
    lugre_sigma0_n_m: float = setting(number("lugre_sigma0_n_m", 0, 1e9, "N/m", bounds="(]"))
    lugre_sigma1_n_s_m: float = setting(number("lugre_sigma1_n_s_m", 0, 1e6, "N s/m"))
    lugre_sigma2_n_s_m: float = setting(number("lugre_sigma2_n_s_m", 0, 1e5, "N s/m"))
    coulomb_force_n: float = setting(number("coulomb_force_n", 0, 1e4, "N"))
    static_force_n: float = setting(number("static_force_n", 0, 1e4, "N"))
    stribeck_velocity_m_s: float = setting(number("stribeck_velocity_mm_s", 0, 1000, "mm/s",
                                                  _MM, bounds="(]"))
    end_stop_stiffness_n_m: float = setting(number("end_stop_stiffness_n_m", 0, 1e10, "N/m",
                                                   bounds="(]"))
    end_stop_damping_n_s_m: float = setting(number("end_stop_damping_n_s_m", 0, 1e6,
                                                   "N s/m"))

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

    In the file each key is one value for all six valves or a list
    ``[1A, 1B, 2A, 2B, 3A, 3B]``.
    """

    sonic_conductance_max_m3_s_pa: float = setting(number(
        "sonic_conductance_max_m3_s_pa", 0, 1e-6, "m^3/(s Pa)", bounds="(]"))
    critical_pressure_ratio: float = setting(number("critical_pressure_ratio", 0, 0.999,
                                                    bounds="(]"))
    spool_time_constant_s: float = setting(number("spool_time_constant_ms", 0, 1000, "ms",
                                                  1e-3, bounds="(]"))
    dead_zone: float = setting(number("dead_zone", 0, 0.5))
    leakage_fraction: float = setting(number("leakage_fraction", 0, 0.1))
    spool_model: str = setting(choice("spool_model", SPOOL_MODELS, default="second-order"),
                               code_default=True)
    spool_bandwidth_hz: float = setting(number("spool_bandwidth_hz", 0, 2000, "Hz",
                                               bounds="(]", default=100.0), code_default=True)
    spool_damping: float = setting(number("spool_damping", 0.2, 2.0, default=0.7),
                                   code_default=True)
    spool_full_stroke_s: float = setting(number("spool_full_stroke_ms", 0, 100, "ms", 1e-3,
                                                bounds="(]", default=3.0), code_default=True)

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
    """Air supply and thermodynamics; pressures absolute, Pa.

    The file gives the supply as gauge pressure (above ambient), in bar; up to 10 bar,
    the rating of common pneumatic valves and cylinders.
    """

    supply_pressure_pa: float = setting(number("supply_pressure_gauge_bar", 0, 10,
                                               "bar gauge", bounds="(]",
                                               to_si=_absolute_supply))
    ambient_pressure_pa: float = setting(number("ambient_pressure_pa", 5e4, 1.1e5, "Pa"))
    supply_temperature_k: float = setting(number("supply_temperature_k", 250, 350, "K"))
    gas_constant_j_kg_k: float = setting(number("gas_constant_j_kg_k", 100, 5000, "J/(kg K)"))
    polytropic_exponent: float = setting(number("polytropic_exponent", 1.0, 1.4))
    iso6358_reference_density_kg_m3: float = setting(number(
        "iso6358_reference_density_kg_m3", 0.5, 2.0, "kg/m^3"))
    iso6358_reference_temperature_k: float = setting(number(
        "iso6358_reference_temperature_k", 250, 350, "K"))


@dataclass(frozen=True)
class LoadParams:
    """Gravity on the payload carried at the end effector."""

    payload_mass_kg: float = setting(number("payload_mass_kg", 0, 10, "kg"))
    gravity_m_s2: float = setting(number("gravity_m_s2", 0, 20, "m/s^2"))
    gravity_direction: tuple[float, float, float] = setting(number(
        "gravity_direction", -1, 1, count=3))


@dataclass(frozen=True)
class SensorParams:
    """Sensor resolution and noise (noise values are 1-sigma)."""

    encoder_counts_per_rev: int = setting(integer("encoder_counts_per_rev", 1, 100_000_000))
    position_noise_m: float = setting(number("position_noise_um", 0, 1000, "um", 1e-6))
    position_resolution_m: float = setting(number("position_resolution_um", 0, 1000, "um",
                                                  1e-6))
    pressure_noise_pa: float = setting(number("pressure_noise_kpa", 0, 100, "kPa", 1e3))
    pressure_resolution_pa: float = setting(number("pressure_resolution_pa", 0, 1e4, "Pa"))


@dataclass(frozen=True)
class WorkspaceParams:
    """End-effector workspace box (from the home pose) and motion limits, per axis (LR, AP, CC).

    The box is ``[lower, upper]`` per axis with ``lower < 0 < upper`` (the home pose
    inside).
    """

    lr_m: tuple[float, float] = setting(number("lr_mm", -500, 500, "mm", _MM, count=2))
    ap_m: tuple[float, float] = setting(number("ap_mm", -500, 500, "mm", _MM, count=2))
    cc_m: tuple[float, float] = setting(number("cc_mm", -500, 500, "mm", _MM, count=2))
    stroke_margin_m: float = setting(number("stroke_margin_mm", 0, 100, "mm", _MM))
    max_velocity_m_s: tuple[float, float, float] = setting(number(
        "max_velocity_mm_s", 0, 10_000, "mm/s", _MM, bounds="(]", count=3))
    max_acceleration_m_s2: tuple[float, float, float] = setting(number(
        "max_acceleration_mm_s2", 0, 1e6, "mm/s^2", _MM, bounds="(]", count=3))

    @property
    def lower_m(self) -> tuple[float, float, float]:
        """Lower corner of the box (LR, AP, CC), m."""
        return (self.lr_m[0], self.ap_m[0], self.cc_m[0])

    @property
    def upper_m(self) -> tuple[float, float, float]:
        """Upper corner of the box (LR, AP, CC), m."""
        return (self.lr_m[1], self.ap_m[1], self.cc_m[1])


@dataclass(frozen=True)
class ValveBudget:
    """The valve-duty budget every controller profile must respect (optional table).

    Checked by :func:`tumourmimic.report.valve_activity.budget_check`.

    Attributes
    ----------
    hf_rms_max : float, largest RMS of a valve's command above ``hf_cutoff_hz``
    hf_cutoff_hz : float, Hz
    reversals_per_s_max : float, largest number of full supply/exhaust reversals per second
    """

    hf_rms_max: float = setting(number("hf_rms_max", 0, 0.15, bounds="(]", default=0.15),
                                code_default=True)
    hf_cutoff_hz: float = setting(number("hf_cutoff_hz", 0, 20, "Hz", bounds="(]",
                                         default=20.0), code_default=True)
    reversals_per_s_max: float = setting(number("reversals_per_s_max", 0, 50, "1/s",
                                                bounds="(]", default=50.0), code_default=True)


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

#: Tables of the rig file, in order.
TABLES = ("geometry", "cylinders", "valves", "pneumatics", "load", "sensors", "workspace",
          "valve_budget")


def _parse(f: SettingsFile) -> RigParams:
    f.refuse_unknown("", f.doc, {"name", *TABLES})
    name = f.doc.get("name")
    if not isinstance(name, str):
        raise f.fail("missing key; expected a string" if name is None else
                     f"must be a string, got {name!r}", "", "name")
    geometry = f.build(Geometry, "geometry")
    cylinders = f.build_each(CylinderParams, "cylinders", N_CYLINDERS)
    for i, c in enumerate(cylinders):
        if c.rod_m >= c.bore_m:
            raise f.fail(f"rod diameter {c.rod_m / _MM:g} mm must be smaller than the bore "
                         f"{c.bore_m / _MM:g} mm", "cylinders", "rod_mm", i)
        if c.static_force_n < c.coulomb_force_n:
            raise f.fail(f"static force {c.static_force_n:g} N must be >= the Coulomb force "
                         f"{c.coulomb_force_n:g} N", "cylinders", "static_force_n", i)
        home = geometry.home_cylinder_position_m[i]
        if home >= c.stroke_m:
            raise f.fail(f"home position {home / _MM:g} mm of cylinder {i + 1} lies outside "
                         f"its stroke {c.stroke_m / _MM:g} mm", "geometry",
                         "home_cylinder_position_mm", i)
    valves = f.build_each(ValveParams, "valves", N_VALVES)
    pneumatics = f.build(PneumaticParams, "pneumatics")
    load = f.build(LoadParams, "load")
    norm = math.sqrt(sum(d * d for d in load.gravity_direction))
    if not 0.999 < norm < 1.001:
        raise f.fail(f"must be a unit vector, has length {norm:g}", "load",
                     "gravity_direction")
    sensors = f.build(SensorParams, "sensors")
    workspace = f.build(WorkspaceParams, "workspace")
    for key, (lo, hi) in (("lr_mm", workspace.lr_m), ("ap_mm", workspace.ap_m),
                          ("cc_mm", workspace.cc_m)):
        if not lo < 0.0 < hi:
            raise f.fail(f"must be [lower, upper] with lower < 0 < upper (the home pose "
                         f"inside), got [{lo / _MM:g}, {hi / _MM:g}]", "workspace", key)
    budget = f.build(ValveBudget, "valve_budget", f.optional_table("valve_budget"))
    return RigParams(
        name=name, geometry=geometry, cylinders=cylinders, valves=valves,  # type: ignore[arg-type]
        pneumatics=pneumatics, load=load, sensors=sensors, workspace=workspace,
        source=f.source, valve_budget=budget,
    )


def rig_identity(params: RigParams) -> str:
    """A content hash of the rig's physical parameters: 16 hex digits.

    Two rigs with equal parameters have the same identity whatever their file names or
    ``name``; any changed parameter changes it. Stored with a valve map, so that a map is
    used only on the rig it was identified for.
    """
    canonical = repr(replace(params, name="", source=""))
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()[:16]


def parse_rig_toml(text: str, source: str = "<string>") -> RigParams:
    """Parse rig parameters from TOML text (no kinematic checks; see :func:`load_rig`).

    A :class:`RigParameterError` names the file and the key (see
    :func:`~tumourmimic.io.toml_schema.parse_settings`).
    """
    return parse_settings(text, source, RigParameterError, _parse)


def read_rig_file(path: str | Path | None = None) -> RigParams:
    """Read a rig TOML file, or the default rig shipped with the package when ``path`` is None."""
    if path is None:
        text = shipped_text("default_rig.toml")
        return parse_rig_toml(text, "<default rig>")
    return parse_rig_toml(read_user_text(path, RigParameterError), str(path))
