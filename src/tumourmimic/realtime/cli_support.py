"""What ``tumourmimic run --io URL`` needs besides the runner: checks, then the plant."""

from __future__ import annotations

from typing import Any

from tumourmimic.errors import TumourMimicError
from tumourmimic.realtime import protocol as pr
from tumourmimic.realtime.loop import RemotePlant


class IOOptionError(TumourMimicError):
    """An ``--io`` run asked for something the I/O link cannot do."""


def open_remote_plant(url: str, *, faults: tuple[Any, ...]) -> RemotePlant:
    """Check the options of an ``--io`` run; the :class:`RemotePlant` for the runner."""
    try:
        pr.parse_url(url)
    except ValueError as exc:
        raise IOOptionError(f"{exc}", source="io_url") from None
    if faults:
        raise IOOptionError("faults are injected into the plant: with `io_url` they are "
                            "given to the box ('tumourmimic twin serve' takes them)",
                            source="faults")
    # the cascaded controller without --valves: the runner identifies the valves on the
    # box, through the link (RemotePlant.identify_valves)
    return RemotePlant(url)
