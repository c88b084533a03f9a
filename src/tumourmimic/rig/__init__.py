"""The rig: parameters (one TOML file) and kinematics T1, T2 of the 3-axis mechanism.

Both the digital twin and the controller use this package: the twin with the rig's true
parameters, the controller with its nominal ones (see :mod:`tumourmimic.rig.mismatch`).
"""

from __future__ import annotations

from pathlib import Path

from tumourmimic.rig.params import (
    N_CYLINDERS,
    N_VALVES,
    VALVE_NAMES,
    CylinderParams,
    Geometry,
    LoadParams,
    PneumaticParams,
    RigParams,
    SensorParams,
    ValveBudget,
    ValveParams,
    WorkspaceParams,
    parse_rig_toml,
    read_rig_file,
)


def load_rig(path: str | Path | None = None) -> RigParams:
    """Load and fully validate a rig file (the shipped default rig when ``path`` is None).

    Besides the per-key checks of :func:`read_rig_file`, this checks with the kinematics
    that every point of the workspace box is reachable inside the cylinder strokes with the
    stated margin.

    Raises
    ------
    RigParameterError
        Naming the file and the key that is wrong.
    """
    from tumourmimic.rig.kinematics import check_workspace_inside_strokes

    params = read_rig_file(path)
    check_workspace_inside_strokes(params)
    return params


__all__ = [
    "N_CYLINDERS",
    "N_VALVES",
    "VALVE_NAMES",
    "CylinderParams",
    "Geometry",
    "LoadParams",
    "PneumaticParams",
    "RigParams",
    "SensorParams",
    "ValveBudget",
    "ValveParams",
    "WorkspaceParams",
    "load_rig",
    "parse_rig_toml",
    "read_rig_file",
]
