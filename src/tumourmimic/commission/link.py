r"""Commissioning a remote rig through its I/O box (``tumourmimic commission --io``).

The same documented sequence (:func:`~tumourmimic.commission.experiments.run_commissioning`)
runs against the box: the experiments see the box as their plant through
:class:`~tumourmimic.realtime.identify.LinkPlant` (``reset``: HELLO with RESTART;
``hold_pistons``: the ``CMD_HOLD_PISTONS`` flag, confirmed by the box's
``ST_PISTONS_HELD``; ``advance``: one command frame, one sensor frame), and the
commissioning supervisor checks every chunk of readings exactly as on the twin. The box
needs ``CAP_HOLD_PISTONS`` (the supply check, the blocked-piston charges and the chamber
balancing before each sweep hold the pistons).

A failure of the link (no frame for 2 s, the box's own watchdog closing the valves
because this host missed its commands, a hold the box does not confirm) is a stop like
any other: the valves are closed (the box closes them itself when the commands stop or
on BYE), the error says what happened, and the folder keeps the records taken.

There is no ``truth.toml``: the box does not tell its parameters (a simulated box's
evaluation channel carries the true *state*, not the rig), so ``calibrate`` reports no
errors against a truth. To judge the fit against a known truth, commission the twin
itself (no ``--io``); in lock-step, over loopback, ``twin serve --seed N`` gives the
records the twin of the same seed gives without sensor offsets (tested).
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tumourmimic.commission import records as rec_io
from tumourmimic.commission.experiments import (
    CommissioningError,
    CommissionSettings,
    run_commissioning,
)
from tumourmimic.commission.rig_toml import rig_to_toml
from tumourmimic.errors import TumourMimicError
from tumourmimic.rig.params import RigParams

ACTIVITY = "commissioning"


class LinkCommissionPlant:
    """The box as the commissioning plant: a :class:`LinkPlant` whose failures during the
    experiments are stops (:class:`CommissioningError`, ``check="link"``)."""

    def __init__(self, link: Any):
        self.link = link

    def _call(self, fn: Callable[..., np.ndarray | None], *args: Any) -> Any:
        try:
            return fn(*args)
        except CommissioningError:
            raise
        except TumourMimicError as err:
            raise CommissioningError(err.message, source=err.source, check="link") from None

    def reset(self) -> np.ndarray:
        return self._call(self.link.reset)

    def hold_pistons(self, hold: bool) -> None:
        self._call(self.link.hold_pistons, hold)

    def advance(self, u6: np.ndarray, dt_s: float) -> np.ndarray:
        return self._call(self.link.advance, u6, dt_s)


def open_link(url: str, settings: CommissionSettings) -> Any:
    """Connect to the box at ``url`` (``udp://HOST:PORT``); a one-line error if it is not
    there, samples at another rate or cannot hold the pistons (nothing is written)."""
    from tumourmimic.realtime.identify import LinkPlant

    return LinkPlant(url, dt_s=settings.dt_s, error=TumourMimicError, activity=ACTIVITY)


def commission_over_link(out_dir: str | Path, link: Any, nominal: RigParams, *,
                         settings: CommissionSettings | None = None,
                         progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the commissioning sequence through the open ``link`` (:func:`open_link`); write
    the folder (``commission.h5``, ``report.json``; no ``truth.toml``) and close the link.

    Returns the report. On a stop the folder keeps the records taken, the report says
    ``"status": "stopped"`` and why, and the :class:`CommissioningError` is raised again.
    """
    out = Path(out_dir)
    settings = settings or CommissionSettings()
    plant = LinkCommissionPlant(link)
    ack = link.ack
    info = {"plant": f"I/O box {link.url} ({ack.rig_id})",
            "mode": "lock-step" if link.lockstep else "paced",
            "box_rate_hz": float(ack.rate_hz),
            "truth": "none: the I/O box does not tell its parameters"}
    t0 = time.perf_counter()
    status, message, error = "complete", "", None
    # no garbage-collector pause while a paced box waits for the commands
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        records = run_commissioning(plant, nominal, settings, progress=progress)
    except CommissioningError as err:
        records, status, message, error = err.records, "stopped", str(err), err
    finally:
        link.close()  # BYE: the box closes its valves
        if gc_was_enabled:
            gc.enable()
    wall = time.perf_counter() - t0
    info["link"] = dict(link.counts)
    rec_io.write_records(out / rec_io.RECORDS_FILE, records, rig_to_toml(nominal),
                         settings.dt_s, status, message, info)
    report = {"status": status, "message": message, "records": [r.name for r in records],
              "experiments_done": sorted({r.kind for r in records}),
              "simulated_s": round(link.counts["samples"] * settings.dt_s, 3),
              "wall_s": round(wall, 2), **info}
    rec_io.write_report(out, report)
    if error is not None:
        raise error
    return report


__all__ = ["LinkCommissionPlant", "commission_over_link", "open_link"]
