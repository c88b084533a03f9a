"""The digital twin as a commissioning plant: sensor zero offsets, optional breakage.

A real rig's position sensor and encoders read with a zero offset (the sensor's mounting,
the pose at which the incremental encoders were powered up). The twin's sensors have
none, so the commissioning plant adds them on the plant side, after the readings are
taken (as :mod:`tumourmimic.twin.faults` does): ``alpha_m + d_alpha``, ``beta_m + d_beta``,
``x_3,m + d_x3``. The offsets are drawn from the seed (:func:`draw_sensor_offsets`) and are
part of the evaluation-only truth. The twin of ``run`` has no offsets.

Breakage for tests of the stop path: ``"stuck-piston:N"`` clamps cylinder N (1-3) for
good (a seized piston or blocked rod); ``"supply-off"`` runs the twin with the supply at
ambient pressure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from tumourmimic.errors import TumourMimicError
from tumourmimic.experiment.closed_loop import TwinPlant
from tumourmimic.rig import kinematics
from tumourmimic.rig.params import N_CYLINDERS, RigParams
from tumourmimic.twin.plant import Twin

BREAKAGES = ("stuck-piston:1", "stuck-piston:2", "stuck-piston:3", "supply-off")
#: Largest zero offset of the position sensor, m (uniform +-).
X3_OFFSET_MAX_M = 100e-6
#: Largest encoder zero offset, in counts (uniform +-).
ENCODER_OFFSET_MAX_COUNTS = 5.0


def draw_sensor_offsets(rig: RigParams, seed: int) -> np.ndarray:
    """Zero offsets ``[d_alpha rad, d_beta rad, d_x3 m]`` of the seed's twin."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x0FF5E7]))
    q = 2.0 * math.pi / rig.sensors.encoder_counts_per_rev
    return np.array([rng.uniform(-1, 1) * ENCODER_OFFSET_MAX_COUNTS * q,
                     rng.uniform(-1, 1) * ENCODER_OFFSET_MAX_COUNTS * q,
                     rng.uniform(-1, 1) * X3_OFFSET_MAX_M])


def cylinder_offsets(rig: RigParams, sensor_offsets: np.ndarray) -> np.ndarray:
    """The offsets as cylinder positions read at the A-side stops (x = 0), m, shape (3,).

    What the zero check measures: ``T1^-1(T1(0) + d) - 0`` per rotary axis, ``d_x3``.
    """
    phi0 = kinematics.t1(np.zeros(N_CYLINDERS), rig.geometry)
    phi = phi0 + np.array([sensor_offsets[0], sensor_offsets[1], 0.0])
    x = kinematics.t1_inverse(phi, rig.geometry)
    return np.array([x[0], x[1], sensor_offsets[2]])


class CommissionTwinPlant(TwinPlant):
    """:class:`~tumourmimic.experiment.closed_loop.TwinPlant` with sensor offsets and breakage."""

    def __init__(self, twin: Twin, sensor_offsets: np.ndarray | None = None,
                 broken: str | None = None):
        if broken is not None and broken not in BREAKAGES:
            raise TumourMimicError(f"unknown breakage {broken!r}; allowed: "
                                   f"{', '.join(BREAKAGES)}", source="broken")
        super().__init__(twin)
        self.offsets = np.zeros(3) if sensor_offsets is None else np.asarray(
            sensor_offsets, dtype=float)
        self.stuck = int(broken.split(":")[1]) - 1 if broken and broken.startswith(
            "stuck") else None

    def _shift(self, rows: np.ndarray) -> np.ndarray:
        rows = np.array(rows, dtype=float)
        rows[..., :3] += self.offsets
        return rows

    def reset(self) -> np.ndarray:
        s = self.twin.reset()
        if self.stuck is not None:
            self.twin.clamp_piston(self.stuck)
            s = self.twin.read_sensors()
        return self._shift(s)

    def hold_pistons(self, hold: bool) -> None:
        for i in range(N_CYLINDERS):
            if hold:
                self.twin.clamp_piston(i)
            elif i != self.stuck:
                self.twin.release_piston(i)

    def advance(self, u6: np.ndarray, dt_s: float) -> np.ndarray:
        return self._shift(self.twin.advance(u6, dt_s))

    def hold_inputs(self, u6: np.ndarray, dt_s: float, n_samples: int, *,
                    watch: Sequence[int] = (), span: float = math.inf,
                    after: int = 0) -> np.ndarray:
        # The stop test compares readings with readings: offsets cancel.
        return self._shift(self.twin.hold_inputs(u6, dt_s, n_samples, watch=watch,
                                                 span=span, after=after))


def commission_twin(true_rig: RigParams, *, seed: int = 0, sensor_noise: bool = True,
                    broken: str | None = None) -> tuple[CommissionTwinPlant, np.ndarray]:
    """The seed's commissioning plant and its sensor offsets (evaluation-only truth)."""
    rig = true_rig
    if broken == "supply-off":
        pn = rig.pneumatics
        rig = replace(rig, pneumatics=replace(pn, supply_pressure_pa=pn.ambient_pressure_pa
                                              + 1.0))
    offsets = draw_sensor_offsets(true_rig, seed)
    plant = CommissionTwinPlant(Twin(rig, seed=seed, sensor_noise=sensor_noise), offsets,
                                broken)
    return plant, offsets
