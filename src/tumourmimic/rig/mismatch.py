"""Parameter mismatch: the twin's true rig differs from the controller's nominal rig.

On the real rig the controller is designed with datasheet (nominal) values while the
hardware has its own. The digital twin reproduces that: its true parameters are the nominal
ones with every factor drawn from a seeded random generator,

.. math::

    \\theta_{true} = \\theta_{nom} (1 + s |\\delta|), \\quad
    |\\delta| \\sim U(\\delta_{lo}, \\delta_{hi}), \\quad s = \\pm 1 \\text{ with equal chance},

independently per cylinder (masses, friction, dead volumes) and per valve (conductance,
which also gives the manufacturing spread between valves). ``(0, r)`` is a symmetric
uniform spread of +-r; ``(lo, hi)`` with ``lo > 0`` guarantees a mismatch of at least ``lo``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tumourmimic.errors import RigParameterError
from tumourmimic.rig.params import RigParams


@dataclass(frozen=True)
class ParameterMismatch:
    """Relative mismatch ranges ``(lo, hi)`` of ``|delta|`` per parameter group.

    Attributes
    ----------
    mass : reduced masses and payload mass
    friction : LuGre sigma0, sigma1, sigma2, F_C, F_S, v_s (one common factor per
        cylinder for the forces F_C, F_S so that F_S >= F_C is kept)
    conductance : valve sonic conductance, per valve
    dead_volume : chamber dead volumes
    supply_pressure : supply gauge pressure
    sensor_noise : noise 1-sigma of position and pressure sensors
    """

    mass: tuple[float, float] = (0.1, 0.3)
    friction: tuple[float, float] = (0.1, 0.3)
    conductance: tuple[float, float] = (0.1, 0.2)
    dead_volume: tuple[float, float] = (0.1, 0.3)
    supply_pressure: tuple[float, float] = (0.0, 0.0)
    sensor_noise: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("mass", "friction", "conductance", "dead_volume", "supply_pressure",
                     "sensor_noise"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi < 0.95:
                raise RigParameterError(
                    f"mismatch range must satisfy 0 <= lo <= hi < 0.95, got ({lo}, {hi})",
                    source=f"mismatch.{name}",
                )

    def scaled(self, factor: float) -> ParameterMismatch:
        """Every range times ``factor`` (``--mismatch-scale``): ``(lo K, hi K)``.

        Raises :class:`~tumourmimic.errors.RigParameterError` (source ``--mismatch-scale``)
        when a range would reach 0.95 or the factor is negative or not finite.
        """
        k = float(factor)
        if not (k >= 0.0 and k < float("inf")):
            raise RigParameterError(f"must be a finite number >= 0, got {factor!r}",
                                    source="--mismatch-scale")
        ranges = {}
        for name in ("mass", "friction", "conductance", "dead_volume", "supply_pressure",
                     "sensor_noise"):
            lo, hi = getattr(self, name)
            if hi * k >= 0.95:
                limit = min(0.95 / h for h in (self.mass[1], self.friction[1],
                                               self.conductance[1], self.dead_volume[1],
                                               self.supply_pressure[1], self.sensor_noise[1])
                            if h > 0)
                raise RigParameterError(
                    f"{k:g} makes the {name} range ({lo * k:g}, {hi * k:g}); every range "
                    f"must stay below 0.95, so the scale must be < {limit:.3g}",
                    source="--mismatch-scale")
            ranges[name] = (lo * k, hi * k)
        return ParameterMismatch(**ranges)

    @classmethod
    def none(cls) -> ParameterMismatch:
        """No mismatch: the twin is exactly the nominal rig."""
        z = (0.0, 0.0)
        return cls(z, z, z, z, z, z)


def _factor(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    lo, hi = bounds
    # Always two draws per factor, so a zero range leaves every other factor's draw as it
    # is: changing one range of ParameterMismatch does not reshuffle the rest of the rig.
    magnitude = rng.uniform(lo, hi)
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return 1.0 + sign * magnitude


def apply_mismatch(nominal: RigParams, mismatch: ParameterMismatch, seed: int) -> RigParams:
    """Draw a true rig from the nominal one.

    Parameters
    ----------
    nominal : RigParams
        The rig as the controller believes it to be.
    mismatch : ParameterMismatch
        Ranges of the relative deviations.
    seed : int
        Seed of the generator; the same seed gives the same true rig.

    Returns
    -------
    RigParams
        The true rig, with ``name`` suffixed by the seed.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7A1C]))
    cylinders = []
    for cyl in nominal.cylinders:
        f_mass = _factor(rng, mismatch.mass)
        f_fric = _factor(rng, mismatch.friction)
        f_bristle = _factor(rng, mismatch.friction)
        f_vs = _factor(rng, mismatch.friction)
        cylinders.append(replace(
            cyl,
            reduced_mass_kg=cyl.reduced_mass_kg * f_mass,
            coulomb_force_n=cyl.coulomb_force_n * f_fric,
            static_force_n=cyl.static_force_n * f_fric,
            lugre_sigma0_n_m=cyl.lugre_sigma0_n_m * f_bristle,
            lugre_sigma1_n_s_m=cyl.lugre_sigma1_n_s_m * f_bristle,
            lugre_sigma2_n_s_m=cyl.lugre_sigma2_n_s_m * _factor(rng, mismatch.friction),
            stribeck_velocity_m_s=cyl.stribeck_velocity_m_s * f_vs,
            dead_volume_a_m3=cyl.dead_volume_a_m3 * _factor(rng, mismatch.dead_volume),
            dead_volume_b_m3=cyl.dead_volume_b_m3 * _factor(rng, mismatch.dead_volume),
        ))
    valves = [
        replace(v, sonic_conductance_max_m3_s_pa=v.sonic_conductance_max_m3_s_pa
                * _factor(rng, mismatch.conductance))
        for v in nominal.valves
    ]
    pn = nominal.pneumatics
    f_supply = _factor(rng, mismatch.supply_pressure)
    gauge = (pn.supply_pressure_pa - pn.ambient_pressure_pa) * f_supply
    noise = _factor(rng, mismatch.sensor_noise)
    return replace(
        nominal,
        name=f"{nominal.name} [true rig, mismatch seed {seed}]",
        cylinders=tuple(cylinders),
        valves=tuple(valves),
        pneumatics=replace(pn, supply_pressure_pa=pn.ambient_pressure_pa + gauge),
        load=replace(nominal.load,
                     payload_mass_kg=nominal.load.payload_mass_kg * _factor(rng, mismatch.mass)),
        sensors=replace(nominal.sensors,
                        position_noise_m=nominal.sensors.position_noise_m * noise,
                        pressure_noise_pa=nominal.sensors.pressure_noise_pa * noise),
    )
