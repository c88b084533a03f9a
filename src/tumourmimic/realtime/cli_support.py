"""What ``tumourmimic run --io URL`` needs besides the runner: checks, then the plant."""

from __future__ import annotations

from typing import Any

from tumourmimic.errors import TumourMimicError
from tumourmimic.realtime import protocol as pr
from tumourmimic.realtime.loop import RemotePlant


class IOOptionError(TumourMimicError):
    """An ``--io`` run asked for something the I/O link cannot do."""


def open_remote_plant(url: str, *, faults: tuple[Any, ...], controller: str,
                      valve_map: Any) -> RemotePlant:
    """Check the options of an ``--io`` run; the :class:`RemotePlant` for the runner."""
    try:
        pr.parse_url(url)
    except ValueError as exc:
        raise IOOptionError(f"{exc}", source="--io") from None
    if faults:
        raise IOOptionError("faults are injected into the plant: with --io give --fault to "
                            "'tumourmimic twin serve'", source="--fault")
    if controller == "cascaded" and valve_map is None:
        raise IOOptionError("the cascaded controller needs the valve map; with --io give "
                            "--valves FILE (from 'tumourmimic identify --out FILE' or the "
                            "rig's commissioning)", source="--valves")
    return RemotePlant(url)
