"""Controller settings: one TOML file loaded into frozen, validated dataclasses.

The file (``data/controller.toml`` is the shipped default) uses user units named in its
keys (Hz, ms, bar gauge, kPa, 1/mm ...); the dataclasses hold SI units only and their field
names end in the unit. Every invalid value raises
:class:`~tumourmimic.errors.ControllerParameterError` whose ``source`` is
``"<file>: <table>.<key>"``.

Gains follow from bandwidths (see :mod:`tumourmimic.control.position_loop`,
:mod:`tumourmimic.control.observer`, :mod:`tumourmimic.control.pressure_loop`); the file
holds the bandwidths, not the gains, of the cascaded controller.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from tumourmimic.errors import ControllerParameterError
from tumourmimic.io.text_files import read_user_text

N_CYLINDERS = 3

#: A setting given once for every cylinder or once per cylinder ``(c1, c2, c3)``.
PerCylinder = float | tuple[float, float, float]

#: Fields of :class:`CascadedParams` the file may give per cylinder (a list of three).
PER_CYLINDER_FIELDS = ("outer_bandwidth_hz", "outer_damping", "integral_ratio",
                       "observer_bandwidth_hz", "pressure_time_constant_s", "spool_pole_s",
                       "pressure_level_pa", "friction_model_scale", "friction_observer_gains")


@dataclass(frozen=True)
class RateParams:
    """Sampling rates of the multi-rate controller.

    Attributes
    ----------
    control_rate_hz : float, Hz
        Rate of the sensor sampling, the pressure loops and the observer.
    outer_rate_hz : float, Hz
        Rate of the position loops; ``control_rate_hz / outer_rate_hz`` is a whole number.
    """

    control_rate_hz: float
    outer_rate_hz: float

    @property
    def dt_s(self) -> float:
        """Inner sample time ``T = 1 / control_rate_hz``, s."""
        return 1.0 / self.control_rate_hz

    @property
    def outer_divider(self) -> int:
        """Inner samples per outer sample."""
        return round(self.control_rate_hz / self.outer_rate_hz)


@dataclass(frozen=True)
class CascadedParams:
    """Bandwidths and limits of the cascaded flatness-based controller (SI).

    Attributes
    ----------
    outer_bandwidth_hz : float, Hz
        Position loop pole pair ``s^2 + 2 zeta w s + w^2``, ``w = 2 pi f``.
    outer_damping : float
        ``zeta`` of that pole pair.
    integral_ratio : float
        Integral pole at ``-integral_ratio * w`` (0 switches the integral off).
    integral_limit_n : float, N
        Anti-windup clamp of the integral's force contribution.
    observer_bandwidth_hz : float, Hz
        The observer's triple pole at ``-2 pi f`` (mapped to ``z = exp(-2 pi f T)``).
    pressure_time_constant_s : float, s
        Pressure loop time constant ``T_p``: its dominant closed-loop pole ``exp(-T/T_p)``.
    spool_pole_s : float, s
        Time constant of its second pole (the valve spool under feedback); 0 puts it at
        ``z = 0`` (deadbeat). See :mod:`tumourmimic.control.pressure_loop`.
    pressure_level_pa : float, Pa (gauge)
        Mean chamber pressure above ambient at zero force.
    pressure_margin_pa : float, Pa
        Desired pressures stay inside ``[p_0 + margin, p_S - margin]``.
    force_filter_s : float, s
        Time constant of a first-order filter on the measured piston force (0: off).
    disturbance_at_control_rate : bool
        True: between two outer samples the desired force follows the observer's latest
        disturbance estimate (the observer runs at the control rate), so the disturbance
        compensation is not held for the whole outer sample.
    friction_feedforward : float
        Fraction ``kappa`` of the nominal Coulomb force fed forward in the direction of the
        reference velocity (0: off).
    friction_stribeck : float
        0 or 1: include the Stribeck part ``(F_S - F_C) exp(-(v/v_s)^2)`` in it.
    friction_velocity_m_s : float, m/s
        Velocity scale ``v_f`` of that feed-forward (``tanh(x_d' / v_f)``).
    pressure_observer_hz : float, Hz
        Bandwidth of the per-chamber pressure observer whose estimate the pressure loop
        feeds back (correction gain ``L_p = 1 - exp(-2 pi f T)``); 0 feeds back the
        reading itself. See :mod:`tumourmimic.control.pressure_loop`.
    deadzone_linear_fraction : float
        ``eps``: the valve inverse is linear through zero flow for ``|m'| < eps m'_max(p)``
        (no jump across the dead zone); 0 is the plain inverse.
    encoder_observer : "linear" or "cell"
        Estimator of the encoder cylinders 1 and 2: the linear observer (as cylinder 3) or
        the quantisation-aware cell observer (:mod:`tumourmimic.control.observer`).
    cell_force_noise_n_sqrt_s : float, N/sqrt(s)
        Cell Kalman filter: intensity ``s_U`` of the random walk it assumes for ``F_U``
        (process noise ``s_U^2 T`` per sample); larger follows stick-slip faster.
    cell_edge_noise_m : float, m
        Cell Kalman filter: standard deviation floor of the edge-crossing measurement.
    cell_bound_cells : float
        Cell Kalman filter: ``beta``, its position variance is kept below ``(beta q)^2``.
    friction_observer : "off" or "lugre"
        "lugre": the observer (linear, all cylinders) carries the nominal LuGre friction
        model driven by its velocity estimate, ``F_U`` only the residual; the position
        law compensates the friction estimate as well
        (:mod:`tumourmimic.control.observer`). "off": ``F_U`` lumps everything.
    friction_observer_gains : "presliding" or "mass" (or a tuple of three of them)
        Model the LuGre observer's gains are placed on: the pre-sliding linearisation
        (mass on the bristle spring ``sigma_0``, damping ``sigma_1 + sigma_2``) or the
        free mass (the gains of the lumped observer).
    friction_model_scale : float
        ``kappa``: the observer's model carries ``kappa`` times every nominal LuGre force
        (``sigma_0, sigma_1, sigma_2, F_C, F_S``; the bristle state is unchanged), ``F_U``
        the rest (1: the nominal model).
    friction_cylinders : tuple of int
        Cylinders (0-based) whose observer carries the model.
    friction_prediction_s : float, s
        Horizon ``tau`` over which the friction estimate is predicted for the position law
        (the force reaches the piston through the spool and the pressures later); 0: the
        estimate of the sample.

    The fields named in :data:`PER_CYLINDER_FIELDS` hold either one value for all three
    cylinders or a tuple of three (cylinders 1, 2, 3; the file gives a list);
    :meth:`for_cylinder` resolves them.
    """

    outer_bandwidth_hz: PerCylinder
    outer_damping: PerCylinder
    integral_ratio: PerCylinder
    integral_limit_n: float
    observer_bandwidth_hz: PerCylinder
    pressure_time_constant_s: PerCylinder
    spool_pole_s: PerCylinder
    pressure_level_pa: PerCylinder
    pressure_margin_pa: float
    force_filter_s: float
    disturbance_at_control_rate: bool
    friction_feedforward: float
    friction_stribeck: float
    friction_velocity_m_s: float
    pressure_observer_hz: float = 0.0
    deadzone_linear_fraction: float = 0.0
    encoder_observer: str = "linear"
    cell_force_noise_n_sqrt_s: float = 30.0
    cell_edge_noise_m: float = 1.0e-6
    cell_bound_cells: float = 1000.0
    friction_observer: str = "off"
    friction_observer_gains: str | tuple[str, str, str] = "presliding"
    friction_model_scale: PerCylinder = 1.0
    friction_cylinders: tuple[int, ...] = (0, 1, 2)
    friction_prediction_s: float = 0.0

    def for_cylinder(self, i: int) -> CascadedParams:
        """The settings of cylinder ``i`` (0-based): every per-cylinder tuple -> its value."""
        changes = {name: value[i] for name in PER_CYLINDER_FIELDS
                   if isinstance(value := getattr(self, name), tuple)}
        return replace(self, **changes) if changes else self


@dataclass(frozen=True)
class PIDParams:
    """PID baseline per cylinder, SI (valve input per metre ...).

    ``u = kp e + ki int(e) + kd e' + kv x_d'`` with ``e = x_d - x``; then the dead-band
    compensation ``u + d sign(u)``; ``u_A = u``, ``u_B = -u``.

    Attributes
    ----------
    kp_per_m : tuple of 3 float, 1/m
    ki_per_m_s : tuple of 3 float, 1/(m s)
    kd_s_per_m : tuple of 3 float, s/m
    kv_s_per_m : tuple of 3 float, s/m
    deadband_compensation : tuple of 3 float
    derivative_filter_s : float, s
    integral_limit : float
        Anti-windup clamp of ``|ki int(e)|`` (valve input).
    deadband_width : float
        Width ``w`` of the linear band of the dead-band compensation: ``u + d u / w`` for
        ``|u| < w`` (continuous through zero), ``u + d sign(u)`` beyond; 0 is the step.
    """

    kp_per_m: tuple[float, float, float]
    ki_per_m_s: tuple[float, float, float]
    kd_s_per_m: tuple[float, float, float]
    kv_s_per_m: tuple[float, float, float]
    deadband_compensation: tuple[float, float, float]
    derivative_filter_s: float
    integral_limit: float
    deadband_width: float = 0.0


@dataclass(frozen=True)
class ControllerParams:
    """All controller settings; immutable, SI units."""

    rates: RateParams
    cascaded: CascadedParams
    pid: PIDParams
    source: str = "<default controller>"

    def with_cascaded(self, **changes: float) -> ControllerParams:
        """A copy with some cascaded settings replaced (SI field names), validated."""
        out = replace(self, cascaded=replace(self.cascaded, **changes))
        validate(out)
        return out

    def with_pid(self, **changes: Any) -> ControllerParams:
        """A copy with some PID settings replaced (SI field names), validated."""
        out = replace(self, pid=replace(self.pid, **changes))
        validate(out)
        return out


# ----------------------------------------------------------------------------- parsing


def _where(source: str, table: str, key: str) -> str:
    return f"{source}: {table}.{key}"


def _number(doc: dict[str, Any], table: str, key: str, source: str, *, low: float,
            high: float = math.inf, low_open: bool = True) -> float:
    tab = doc.get(table, {})
    if key not in tab:
        raise ControllerParameterError("missing key", source=_where(source, table, key))
    value = tab[key]
    return _check(value, _where(source, table, key), low, high, low_open)


def _check(value: Any, where: str, low: float, high: float, low_open: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ControllerParameterError(f"must be a number, got {value!r}", source=where)
    v = float(value)
    if not math.isfinite(v):
        raise ControllerParameterError(f"must be finite, got {v}", source=where)
    bad_low = v <= low if low_open else v < low
    if bad_low or v > high:
        lo = "(" if low_open else "["
        raise ControllerParameterError(
            f"must lie in {lo}{low:g}, {high:g}], got {v:g}", source=where)
    return v


def _flag(doc: dict[str, Any], table: str, key: str, source: str) -> bool:
    tab = doc.get(table, {})
    where = _where(source, table, key)
    if key not in tab:
        raise ControllerParameterError("missing key", source=where)
    value = tab[key]
    if not isinstance(value, bool):
        raise ControllerParameterError(f"must be true or false, got {value!r}", source=where)
    return value


def _optional(doc: dict[str, Any], table: str, key: str, source: str, default: float,
              **kw: Any) -> float:
    # An optional number (a file without it gets ``default``).
    if key not in doc.get(table, {}):
        return default
    return _number(doc, table, key, source, **kw)


def _choice(doc: dict[str, Any], table: str, key: str, source: str, choices: tuple[str, ...],
            default: str) -> str:
    # An optional key whose value is one of ``choices``.
    value = doc.get(table, {}).get(key, default)
    if value not in choices:
        raise ControllerParameterError(
            f"must be one of {', '.join(repr(c) for c in choices)}, got {value!r}",
            source=_where(source, table, key))
    return str(value)


def _choices(doc: dict[str, Any], table: str, key: str, source: str,
             choices: tuple[str, ...], default: str) -> str | tuple[str, str, str]:
    # As :func:`_choice`, or a list of three choices (cylinders 1, 2, 3); three equal
    # choices give the one.
    value = doc.get(table, {}).get(key, default)
    if not isinstance(value, list):
        return _choice(doc, table, key, source, choices, default)
    if len(value) != N_CYLINDERS:
        raise ControllerParameterError(
            f"needs one value or {N_CYLINDERS} (one per cylinder), got {len(value)}",
            source=_where(source, table, key))
    out = tuple(_choice({table: {key: v}}, table, key, source, choices, default)
                for v in value)
    return out[0] if out[0] == out[1] == out[2] else out  # type: ignore[return-value]


def _cylinders(doc: dict[str, Any], table: str, key: str, source: str
               ) -> tuple[int, ...]:
    # An optional list of cylinder numbers 1..3 (the file's numbering), returned 0-based.
    value = doc.get(table, {}).get(key, [1, 2, 3])
    where = _where(source, table, key)
    if (not isinstance(value, list) or len(set(value)) != len(value)
            or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= N_CYLINDERS
                       for v in value)):
        raise ControllerParameterError(
            f"must be a list of distinct cylinder numbers 1-{N_CYLINDERS}, got {value!r}",
            source=where)
    return tuple(sorted(v - 1 for v in value))


#: Estimators of the encoder cylinders (``cascaded.encoder_observer``).
ENCODER_OBSERVERS = ("linear", "cell")
#: Friction models of the observer (``cascaded.friction_observer``).
FRICTION_OBSERVERS = ("off", "lugre")
#: Models the LuGre observer's gains are placed on (``cascaded.friction_observer_gains``).
FRICTION_OBSERVER_GAINS = ("presliding", "mass")


def _per_cylinder(doc: dict[str, Any], table: str, key: str, source: str, *, low: float,
                  high: float = math.inf, low_open: bool = False,
                  default: float | None = None) -> tuple[float, float, float]:
    tab = doc.get(table, {})
    where = _where(source, table, key)
    if key not in tab:
        if default is not None:
            return (default, default, default)
        raise ControllerParameterError("missing key", source=where)
    value = tab[key]
    if isinstance(value, list):
        if len(value) != N_CYLINDERS:
            raise ControllerParameterError(
                f"needs one value or {N_CYLINDERS} (one per cylinder), got {len(value)}",
                source=where)
        return tuple(_check(v, f"{where}[{i}]", low, high, low_open)  # type: ignore[return-value]
                     for i, v in enumerate(value))
    v = _check(value, where, low, high, low_open)
    return (v, v, v)


def _number_or_list(doc: dict[str, Any], table: str, key: str, source: str, scale: float,
                    *, low: float, high: float = math.inf, low_open: bool = True,
                    default: float | None = None) -> PerCylinder:
    # One number (every cylinder) or a list of three (cylinders 1, 2, 3), times ``scale``;
    # a list of three equal values gives the number.
    v = _per_cylinder(doc, table, key, source, low=low, high=high, low_open=low_open,
                      default=default)
    if v[0] == v[1] == v[2]:
        return v[0] * scale
    return (v[0] * scale, v[1] * scale, v[2] * scale)


_KNOWN = {
    "rates": {"control_rate_hz", "outer_rate_hz"},
    "cascaded": {"outer_bandwidth_hz", "outer_damping", "integral_ratio", "integral_limit_n",
                 "observer_bandwidth_hz", "pressure_time_constant_ms", "spool_pole_ms",
                 "pressure_level_bar", "pressure_margin_kpa", "force_filter_ms",
                 "disturbance_at_control_rate",
                 "friction_feedforward", "friction_stribeck", "friction_velocity_mm_s",
                 "pressure_observer_hz", "deadzone_linear_fraction",
                 "encoder_observer", "cell_force_noise_n_sqrt_s", "cell_edge_noise_um",
                 "cell_bound_cells", "friction_observer", "friction_observer_gains",
                 "friction_model_scale", "friction_cylinders", "friction_prediction_ms"},
    "pid": {"kp_per_mm", "ki_per_mm_s", "kd_s_per_mm", "kv_s_per_mm", "deadband_compensation",
            "derivative_filter_ms", "integral_limit", "deadband_width"},
}


def _parse(doc: dict[str, Any], source: str) -> ControllerParams:
    for table, value in doc.items():
        if table not in _KNOWN:
            raise ControllerParameterError(
                f"unknown table (known: {', '.join(sorted(_KNOWN))})", source=f"{source}: {table}")
        if not isinstance(value, dict):
            raise ControllerParameterError("must be a table", source=f"{source}: {table}")
        for key in value:
            if key not in _KNOWN[table]:
                raise ControllerParameterError("unknown key", source=_where(source, table, key))
    for table in _KNOWN:
        if table not in doc:
            raise ControllerParameterError("missing table", source=f"{source}: {table}")

    def num(table: str, key: str, **kw: Any) -> float:
        return _number(doc, table, key, source, **kw)

    rates = RateParams(
        control_rate_hz=num("rates", "control_rate_hz", low=0.0, high=1.0e5),
        outer_rate_hz=num("rates", "outer_rate_hz", low=0.0, high=1.0e5),
    )
    def per(key: str, scale: float, **kw: Any) -> PerCylinder:
        return _number_or_list(doc, "cascaded", key, source, scale, **kw)

    ms = 1.0e-3
    cascaded = CascadedParams(
        outer_bandwidth_hz=per("outer_bandwidth_hz", 1.0, low=0.0),
        outer_damping=per("outer_damping", 1.0, low=0.0, high=5.0),
        integral_ratio=per("integral_ratio", 1.0, low=0.0, high=2.0, low_open=False),
        integral_limit_n=num("cascaded", "integral_limit_n", low=0.0, low_open=False),
        observer_bandwidth_hz=per("observer_bandwidth_hz", 1.0, low=0.0),
        pressure_time_constant_s=per("pressure_time_constant_ms", ms, low=0.0),
        spool_pole_s=per("spool_pole_ms", ms, low=0.0, low_open=False),
        pressure_level_pa=per("pressure_level_bar", 1.0e5, low=0.0),
        pressure_margin_pa=num("cascaded", "pressure_margin_kpa", low=0.0,
                               low_open=False) * 1.0e3,
        force_filter_s=num("cascaded", "force_filter_ms", low=0.0, low_open=False) * ms,
        disturbance_at_control_rate=_flag(doc, "cascaded", "disturbance_at_control_rate",
                                          source),
        friction_feedforward=num("cascaded", "friction_feedforward", low=0.0, high=1.5,
                                 low_open=False),
        friction_stribeck=num("cascaded", "friction_stribeck", low=0.0, high=1.0,
                              low_open=False),
        friction_velocity_m_s=num("cascaded", "friction_velocity_mm_s", low=0.0) * 1e-3,
        pressure_observer_hz=num("cascaded", "pressure_observer_hz", low=0.0,
                                 low_open=False),
        deadzone_linear_fraction=num("cascaded", "deadzone_linear_fraction", low=0.0,
                                     high=0.5, low_open=False),
        encoder_observer=_choice(doc, "cascaded", "encoder_observer", source,
                                 ENCODER_OBSERVERS, "linear"),
        cell_force_noise_n_sqrt_s=_optional(doc, "cascaded", "cell_force_noise_n_sqrt_s",
                                            source, 30.0, low=0.0),
        cell_edge_noise_m=_optional(doc, "cascaded", "cell_edge_noise_um", source, 1.0,
                                    low=0.0) * 1e-6,
        cell_bound_cells=_optional(doc, "cascaded", "cell_bound_cells", source, 1000.0,
                                   low=0.5, low_open=False),
        friction_observer=_choice(doc, "cascaded", "friction_observer", source,
                                  FRICTION_OBSERVERS, "off"),
        friction_observer_gains=_choices(doc, "cascaded", "friction_observer_gains", source,
                                         FRICTION_OBSERVER_GAINS, "presliding"),
        friction_model_scale=per("friction_model_scale", 1.0, low=0.0, high=1.5,
                                 low_open=False, default=1.0),
        friction_cylinders=_cylinders(doc, "cascaded", "friction_cylinders", source),
        friction_prediction_s=_optional(doc, "cascaded", "friction_prediction_ms", source,
                                        0.0, low=0.0, high=20.0, low_open=False) * ms,
    )

    def cyl(key: str, scale: float, **kw: Any) -> tuple[float, float, float]:
        v = _per_cylinder(doc, "pid", key, source, **kw)
        return (v[0] * scale, v[1] * scale, v[2] * scale)

    pid = PIDParams(
        kp_per_m=cyl("kp_per_mm", 1e3, low=0.0),
        ki_per_m_s=cyl("ki_per_mm_s", 1e3, low=0.0),
        kd_s_per_m=cyl("kd_s_per_mm", 1e3, low=0.0),
        kv_s_per_m=cyl("kv_s_per_mm", 1e3, low=0.0),
        deadband_compensation=cyl("deadband_compensation", 1.0, low=0.0, high=0.5),
        derivative_filter_s=num("pid", "derivative_filter_ms", low=0.0, low_open=False) * ms,
        integral_limit=num("pid", "integral_limit", low=0.0, high=1.0, low_open=False),
        deadband_width=num("pid", "deadband_width", low=0.0, high=1.0, low_open=False),
    )
    out = ControllerParams(rates=rates, cascaded=cascaded, pid=pid, source=source)
    validate(out)
    return out


def validate(params: ControllerParams) -> None:
    """Cross-checks between settings (the per-key ranges are checked while parsing).

    Raises
    ------
    ControllerParameterError
        Naming the key whose value does not fit the others.
    """
    src = params.source
    r = params.rates
    ratio = r.control_rate_hz / r.outer_rate_hz
    if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-9:
        raise ControllerParameterError(
            f"control_rate_hz / outer_rate_hz must be a whole number >= 1, got {ratio:g}",
            source=_where(src, "rates", "outer_rate_hz"))
    c_all = params.cascaded
    for f in fields(c_all):
        v = getattr(c_all, f.name)
        if f.name in PER_CYLINDER_FIELDS and isinstance(v, tuple) and (
                len(v) != N_CYLINDERS or not all(isinstance(x, int | float | str) for x in v)):
            raise ControllerParameterError(
                f"needs one value or {N_CYLINDERS} (one per cylinder), got {v!r}",
                source=_where(src, "cascaded", f.name))
    for i in range(N_CYLINDERS):
        c = c_all.for_cylinder(i)
        _validate_cylinder(c, r, src, "" if c is c_all else f" (cylinder {i + 1})")
    c = c_all
    if c.pressure_observer_hz >= r.control_rate_hz / 4.0:
        raise ControllerParameterError(
            f"pressure observer {c.pressure_observer_hz:g} Hz must stay below a quarter of "
            f"the control rate ({r.control_rate_hz:g} Hz)",
            source=_where(src, "cascaded", "pressure_observer_hz"))
    if c.encoder_observer not in ENCODER_OBSERVERS:
        raise ControllerParameterError(
            f"must be one of {', '.join(ENCODER_OBSERVERS)}, got {c.encoder_observer!r}",
            source=_where(src, "cascaded", "encoder_observer"))
    if c.friction_observer not in FRICTION_OBSERVERS:
        raise ControllerParameterError(
            f"must be one of {', '.join(FRICTION_OBSERVERS)}, got {c.friction_observer!r}",
            source=_where(src, "cascaded", "friction_observer"))
    if c.friction_observer == "lugre" and c.encoder_observer == "cell":
        raise ControllerParameterError(
            "the LuGre friction observer extends the linear observer; it cannot be combined "
            "with encoder_observer = \"cell\"",
            source=_where(src, "cascaded", "friction_observer"))
    for f in fields(c):
        v = getattr(c, f.name)
        if isinstance(v, str) or f.name == "friction_cylinders":
            continue
        values = v if isinstance(v, tuple) else (v,)
        if not all(isinstance(x, bool | str) or math.isfinite(x) for x in values):
            raise ControllerParameterError(f"must be finite, got {v}",
                                           source=_where(src, "cascaded", f.name))


def _validate_cylinder(c: CascadedParams, r: RateParams, src: str, which: str) -> None:
    # The cross-checks of the per-cylinder settings of one cylinder (``c`` resolved by
    # :meth:`CascadedParams.for_cylinder`); ``which`` names the cylinder in the message.
    nyquist_outer = r.outer_rate_hz / 2.0
    if c.friction_observer_gains not in FRICTION_OBSERVER_GAINS:
        raise ControllerParameterError(
            f"must be one of {', '.join(FRICTION_OBSERVER_GAINS)}, got "
            f"{c.friction_observer_gains!r}{which}",
            source=_where(src, "cascaded", "friction_observer_gains"))
    if c.outer_bandwidth_hz >= nyquist_outer / 2.0:
        raise ControllerParameterError(
            f"outer bandwidth {c.outer_bandwidth_hz:g} Hz{which} must stay below a quarter "
            f"of the outer rate ({r.outer_rate_hz:g} Hz)",
            source=_where(src, "cascaded", "outer_bandwidth_hz"))
    if c.observer_bandwidth_hz >= r.control_rate_hz / 4.0:
        raise ControllerParameterError(
            f"observer bandwidth {c.observer_bandwidth_hz:g} Hz{which} must stay below a "
            f"quarter of the control rate ({r.control_rate_hz:g} Hz)",
            source=_where(src, "cascaded", "observer_bandwidth_hz"))
    if c.pressure_time_constant_s < 0.25 * r.dt_s:
        raise ControllerParameterError(
            f"pressure time constant {c.pressure_time_constant_s * 1e3:g} ms{which} must be at "
            f"least a quarter of the control period ({r.dt_s * 1e3:g} ms)",
            source=_where(src, "cascaded", "pressure_time_constant_ms"))
    if c.spool_pole_s > c.pressure_time_constant_s:
        raise ControllerParameterError(
            f"spool pole {c.spool_pole_s * 1e3:g} ms{which} must not be slower than the "
            f"pressure time constant {c.pressure_time_constant_s * 1e3:g} ms",
            source=_where(src, "cascaded", "spool_pole_ms"))


def parse_controller_toml(text: str, source: str = "<string>") -> ControllerParams:
    """Parse controller settings from TOML text.

    Raises
    ------
    ControllerParameterError
        Malformed TOML, a missing or unknown key, or a value outside what is allowed;
        ``source`` names the file and the key.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ControllerParameterError(f"not valid TOML: {err}", source=source) from None
    return _parse(doc, source)


#: Shipped controller settings: ``accuracy`` (the default, tuned for the lowest tracking
#: error) and ``valve-friendly`` (both controllers tuned under one valve-activity limit,
#: see :mod:`tumourmimic.report.valve_activity`).
PROFILES = {"accuracy": "controller.toml", "valve-friendly": "controller_valve_friendly.toml"}


def load_controller_params(path: str | Path | None = None, *,
                           profile: str = "accuracy") -> ControllerParams:
    """Load controller settings from ``path``, or a shipped profile when ``path`` is None.

    Raises
    ------
    ControllerParameterError
        Naming the file and the key that is wrong, or an unknown profile.
    """
    if path is None:
        if profile not in PROFILES:
            raise ControllerParameterError(
                f"unknown profile {profile!r}; use {' or '.join(PROFILES)}", source="profile")
        text = resources.files("tumourmimic").joinpath("data", PROFILES[profile]).read_text()
        return parse_controller_toml(text, f"<shipped controller: {profile}>")
    return parse_controller_toml(read_user_text(path, ControllerParameterError), str(path))
