"""Write a :class:`~tumourmimic.rig.params.RigParams` back as a rig TOML file.

The file is the nominal rig's own TOML document with every key this module knows taken
from the dataclasses (user units, as :mod:`tumourmimic.rig.params` reads them); keys it
does not know are kept as the nominal file has them. Reading the written file back with
:func:`tumourmimic.rig.load_rig` gives the same parameters (to the float's last digits).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from tumourmimic.io.text_files import shipped_text
from tumourmimic.rig.params import RigParams


def _base_document(rig: RigParams) -> dict[str, Any]:
    src = rig.source
    if src and not src.startswith("<") and Path(src).is_file():
        text = Path(src).read_text(encoding="utf-8")
    else:
        text = shipped_text("default_rig.toml")
    return tomllib.loads(text)


def rig_document(rig: RigParams, base: dict[str, Any] | None = None) -> dict[str, Any]:
    """The TOML document (nested dicts) of ``rig``, over ``base`` (the nominal file's)."""
    doc = _base_document(rig) if base is None else {k: dict(v) if isinstance(v, dict) else v
                                                     for k, v in base.items()}
    mm = 1e3
    cyl = rig.cylinders
    doc["name"] = rig.name
    g = doc.setdefault("geometry", {})
    geo = rig.geometry
    g["rod_length_home_mm"] = geo.rod_length_home_m * mm
    g["lever_arm_mm"] = [v * mm for v in geo.lever_arm_m]
    g["base_distance_mm"] = [v * mm for v in geo.base_distance_m]
    g["crank_angle_home_rad"] = list(geo.crank_angle_home_rad)
    g["home_cylinder_position_mm"] = [v * mm for v in geo.home_cylinder_position_m]
    c = doc.setdefault("cylinders", {})
    c["bore_mm"] = [x.bore_m * mm for x in cyl]
    c["rod_mm"] = [x.rod_m * mm for x in cyl]
    c["stroke_mm"] = [x.stroke_m * mm for x in cyl]
    c["dead_volume_a_cm3"] = [x.dead_volume_a_m3 * 1e6 for x in cyl]
    c["dead_volume_b_cm3"] = [x.dead_volume_b_m3 * 1e6 for x in cyl]
    c["reduced_mass_kg"] = [x.reduced_mass_kg for x in cyl]
    c["lugre_sigma0_n_m"] = [x.lugre_sigma0_n_m for x in cyl]
    c["lugre_sigma1_n_s_m"] = [x.lugre_sigma1_n_s_m for x in cyl]
    c["lugre_sigma2_n_s_m"] = [x.lugre_sigma2_n_s_m for x in cyl]
    c["coulomb_force_n"] = [x.coulomb_force_n for x in cyl]
    c["static_force_n"] = [x.static_force_n for x in cyl]
    c["stribeck_velocity_mm_s"] = [x.stribeck_velocity_m_s * mm for x in cyl]
    c["end_stop_stiffness_n_m"] = [x.end_stop_stiffness_n_m for x in cyl]
    c["end_stop_damping_n_s_m"] = [x.end_stop_damping_n_s_m for x in cyl]
    v = doc.setdefault("valves", {})
    v["sonic_conductance_max_m3_s_pa"] = [x.sonic_conductance_max_m3_s_pa for x in rig.valves]
    v["critical_pressure_ratio"] = [x.critical_pressure_ratio for x in rig.valves]
    v["spool_time_constant_ms"] = [x.spool_time_constant_s * 1e3 for x in rig.valves]
    v["spool_model"] = rig.valves[0].spool_model
    v["spool_bandwidth_hz"] = [x.spool_bandwidth_hz for x in rig.valves]
    v["spool_damping"] = [x.spool_damping for x in rig.valves]
    v["spool_full_stroke_ms"] = [x.spool_full_stroke_s * 1e3 for x in rig.valves]
    v["dead_zone"] = [x.dead_zone for x in rig.valves]
    v["leakage_fraction"] = [x.leakage_fraction for x in rig.valves]
    p = doc.setdefault("pneumatics", {})
    pn = rig.pneumatics
    p["supply_pressure_gauge_bar"] = (pn.supply_pressure_pa - pn.ambient_pressure_pa) / 1e5
    p["ambient_pressure_pa"] = pn.ambient_pressure_pa
    p["supply_temperature_k"] = pn.supply_temperature_k
    p["gas_constant_j_kg_k"] = pn.gas_constant_j_kg_k
    p["polytropic_exponent"] = pn.polytropic_exponent
    p["iso6358_reference_density_kg_m3"] = pn.iso6358_reference_density_kg_m3
    p["iso6358_reference_temperature_k"] = pn.iso6358_reference_temperature_k
    ld = doc.setdefault("load", {})
    ld["payload_mass_kg"] = rig.load.payload_mass_kg
    ld["gravity_m_s2"] = rig.load.gravity_m_s2
    ld["gravity_direction"] = list(rig.load.gravity_direction)
    s = doc.setdefault("sensors", {})
    se = rig.sensors
    s["encoder_counts_per_rev"] = int(se.encoder_counts_per_rev)
    s["position_noise_um"] = se.position_noise_m * 1e6
    s["position_resolution_um"] = se.position_resolution_m * 1e6
    s["pressure_noise_kpa"] = se.pressure_noise_pa * 1e-3
    s["pressure_resolution_pa"] = se.pressure_resolution_pa
    for key, value in list(doc.items()):
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"non-finite value for {key}")
    return doc


def rig_to_toml(rig: RigParams, header: str = "", base: dict[str, Any] | None = None) -> str:
    """TOML text of ``rig``; ``header`` lines become comments at the top."""
    lines = "".join(f"# {h}\n" if h else "#\n" for h in header.splitlines())
    return lines + ("\n" if lines else "") + tomli_w.dumps(rig_document(rig, base))
