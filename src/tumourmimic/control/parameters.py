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

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from tumourmimic.errors import ControllerParameterError
from tumourmimic.io.text_files import read_user_text, shipped_text
from tumourmimic.io.toml_schema import (
    SettingsFile,
    check_si,
    choice,
    cylinder_list,
    flag,
    key_of,
    keys_of,
    number,
    parse_settings,
    setting,
)

N_CYLINDERS = 3
_MS = 1e-3

#: Estimators of the encoder cylinders (``experimental.encoder_observer``).
ENCODER_OBSERVERS = ("linear", "cell")
#: Friction models of the observer (``cascaded.friction_observer``).
FRICTION_OBSERVERS = ("off", "lugre")
#: Models the LuGre observer's gains are placed on (``cascaded.friction_observer_gains``).
FRICTION_OBSERVER_GAINS = ("presliding", "mass")
#: The table of settings that no shipped profile uses and that measured worse (see
#: docs/tuning.md); they keep their defaults unless a file sets them there.
EXPERIMENTAL = "experimental"


#: A setting given once for every cylinder or once per cylinder ``(c1, c2, c3)``.
PerCylinder = float | tuple[float, float, float]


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

    control_rate_hz: float = setting(number("control_rate_hz", 0, 1e5, "Hz", bounds="(]"))
    outer_rate_hz: float = setting(number("outer_rate_hz", 0, 1e5, "Hz", bounds="(]"))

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

    outer_bandwidth_hz: float | tuple[float, float, float] = setting(number(
        "outer_bandwidth_hz", 0, 1000, "Hz", bounds="(]", count=N_CYLINDERS, collapse=True))
    outer_damping: float | tuple[float, float, float] = setting(number(
        "outer_damping", 0, 5, bounds="(]", count=N_CYLINDERS, collapse=True))
    integral_ratio: float | tuple[float, float, float] = setting(number(
        "integral_ratio", 0, 2, count=N_CYLINDERS, collapse=True))
    integral_limit_n: float = setting(number("integral_limit_n", 0, 1000, "N"))
    observer_bandwidth_hz: float | tuple[float, float, float] = setting(number(
        "observer_bandwidth_hz", 0, 1e4, "Hz", bounds="(]", count=N_CYLINDERS, collapse=True))
    pressure_time_constant_s: float | tuple[float, float, float] = setting(number(
        "pressure_time_constant_ms", 0, 1000, "ms", _MS, bounds="(]", count=N_CYLINDERS,
        collapse=True))
    spool_pole_s: float | tuple[float, float, float] = setting(number(
        "spool_pole_ms", 0, 1000, "ms", _MS, count=N_CYLINDERS, collapse=True))
    pressure_level_pa: float | tuple[float, float, float] = setting(number(
        "pressure_level_bar", 0, 10, "bar gauge", 1.0e5, bounds="(]", count=N_CYLINDERS,
        collapse=True))
    pressure_margin_pa: float = setting(number("pressure_margin_kpa", 0, 500, "kPa", 1.0e3))
    disturbance_at_control_rate: bool = setting(flag("disturbance_at_control_rate"))
    pressure_observer_hz: float = setting(number("pressure_observer_hz", 0, 1e4, "Hz",
                                                 default=0.0))
    deadzone_linear_fraction: float = setting(number("deadzone_linear_fraction", 0, 0.5,
                                                     default=0.0))
    friction_observer: str = setting(choice("friction_observer", FRICTION_OBSERVERS,
                                            default="off"))
    friction_observer_gains: str | tuple[str, str, str] = setting(choice(
        "friction_observer_gains", FRICTION_OBSERVER_GAINS, default="presliding",
        count=N_CYLINDERS, collapse=True))
    friction_model_scale: float | tuple[float, float, float] = setting(number(
        "friction_model_scale", 0, 1.5, default=1.0, count=N_CYLINDERS, collapse=True))
    friction_cylinders: tuple[int, ...] = setting(cylinder_list(
        "friction_cylinders", N_CYLINDERS, default=[1, 2, 3]))
    # [experimental]: no shipped profile uses them, and they measured worse.
    force_filter_s: float = setting(number("force_filter_ms", 0, 1000, "ms", _MS,
                                           default=0.0), table=EXPERIMENTAL)
    friction_feedforward: float = setting(number("friction_feedforward", 0, 1.5, default=0.0),
                                          table=EXPERIMENTAL)
    friction_stribeck: float = setting(number("friction_stribeck", 0, 1, default=0.0),
                                       table=EXPERIMENTAL)
    friction_velocity_m_s: float = setting(number("friction_velocity_mm_s", 0, 1000, "mm/s",
                                                  1e-3, bounds="(]", default=1.0),
                                           table=EXPERIMENTAL)
    friction_prediction_s: float = setting(number("friction_prediction_ms", 0, 20, "ms", _MS,
                                                  default=0.0), table=EXPERIMENTAL)
    encoder_observer: str = setting(choice("encoder_observer", ENCODER_OBSERVERS,
                                           default="linear"), table=EXPERIMENTAL)
    cell_force_noise_n_sqrt_s: float = setting(number(
        "cell_force_noise_n_sqrt_s", 0, 1e4, "N/sqrt(s)", bounds="(]", default=30.0),
        table=EXPERIMENTAL)
    cell_edge_noise_m: float = setting(number("cell_edge_noise_um", 0, 1000, "um", 1e-6,
                                              bounds="(]", default=1.0), table=EXPERIMENTAL)
    cell_bound_cells: float = setting(number("cell_bound_cells", 0.5, 1e6, default=1000.0),
                                      table=EXPERIMENTAL)

    def for_cylinder(self, i: int) -> CascadedParams:
        """The settings of cylinder ``i`` (0-based): every per-cylinder tuple -> its value."""
        changes = {name: value[i] for name in PER_CYLINDER_FIELDS
                   if isinstance(value := getattr(self, name), tuple)}
        return replace(self, **changes) if changes else self


#: Fields of :class:`CascadedParams` the file may give per cylinder (a list of three).
PER_CYLINDER_FIELDS = tuple(name for name, key in keys_of(CascadedParams, every=True).items()
                            if key.collapse)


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

    kp_per_m: tuple[float, float, float] = setting(number(
        "kp_per_mm", 0, 100, "1/mm", 1e3, count=N_CYLINDERS))
    ki_per_m_s: tuple[float, float, float] = setting(number(
        "ki_per_mm_s", 0, 1000, "1/(mm s)", 1e3, count=N_CYLINDERS))
    kd_s_per_m: tuple[float, float, float] = setting(number(
        "kd_s_per_mm", 0, 10, "s/mm", 1e3, count=N_CYLINDERS))
    kv_s_per_m: tuple[float, float, float] = setting(number(
        "kv_s_per_mm", 0, 10, "s/mm", 1e3, count=N_CYLINDERS))
    deadband_compensation: tuple[float, float, float] = setting(number(
        "deadband_compensation", 0, 0.5, count=N_CYLINDERS))
    derivative_filter_s: float = setting(number("derivative_filter_ms", 0, 1000, "ms", _MS))
    integral_limit: float = setting(number("integral_limit", 0, 1))
    deadband_width: float = setting(number("deadband_width", 0, 1, default=0.0))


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

#: Tables of the controller file.
TABLES = ("rates", "cascaded", "pid", EXPERIMENTAL)


def _parse(f: SettingsFile) -> ControllerParams:
    f.refuse_unknown("", f.doc, set(TABLES))
    # a key of [experimental] written in [cascaded] is refused with the table it belongs in
    f.hints = {key.name: f"it belongs in the [{EXPERIMENTAL}] table"
               for key in keys_of(CascadedParams, EXPERIMENTAL).values()}
    rates = f.build(RateParams, "rates")
    cascaded = f.build(CascadedParams, "cascaded")
    f.hints = {}
    pid = f.build(PIDParams, "pid")
    out = ControllerParams(rates=rates, cascaded=cascaded, pid=pid, source=f.source)
    _validate(out, checked=True, settings_file=f)
    return out


def validate(params: ControllerParams) -> None:
    """Check every setting against its range and the settings against each other.

    Raises
    ------
    ControllerParameterError
        Naming the key whose value does not fit (``source``) and the field (``parameter``).
    """
    _validate(params, checked=False)


class _Fail:
    # Errors of the cross-checks: the key of a field in the file (source, line) and the
    # field itself (parameter).
    def __init__(self, source: str, settings_file: SettingsFile | None):
        self.source = source
        self.file = settings_file

    def __call__(self, cls: type, name: str, message: str) -> ControllerParameterError:
        table = {RateParams: "rates", PIDParams: "pid"}.get(cls, "cascaded")
        table = _TABLE_OF.get(name, table)
        key = key_of(cls, name).name
        line = self.file.line_of(table, key) if self.file is not None else None
        return ControllerParameterError(message, source=f"{self.source}: {table}.{key}",
                                        line=line, parameter=name)


#: Fields of :class:`CascadedParams` that live in another table of the file.
_TABLE_OF = {name: EXPERIMENTAL for name in keys_of(CascadedParams, EXPERIMENTAL)}


def _validate(params: ControllerParams, *, checked: bool,
              settings_file: SettingsFile | None = None) -> None:
    # ``checked``: the per-key ranges were checked while parsing (else check them here).
    src = params.source
    fail = _Fail(src, settings_file)
    r = params.rates
    c_all = params.cascaded
    if not checked:
        check_si(r, "rates", src, ControllerParameterError)
        for name, key in keys_of(CascadedParams, every=True).items():
            v = getattr(c_all, name)
            if key.count is not None and isinstance(v, tuple) and not key.cylinders and (
                    len(v) != N_CYLINDERS or not all(isinstance(x, int | float | str)
                                                     for x in v)):
                raise fail(CascadedParams, name, f"needs one value or a list of {N_CYLINDERS} "
                           f"(one per cylinder), got {v!r}")
            values = v if isinstance(v, tuple) else (v,)
            if key.kind is str and not all(x in key.choices for x in values):
                raise fail(CascadedParams, name, f"must be {key.describe()}, got {v!r}")
        for table in (None, EXPERIMENTAL):
            check_si(c_all, table or "cascaded", src, ControllerParameterError,
                     keys_of(CascadedParams, table))
        check_si(params.pid, "pid", src, ControllerParameterError)
    ratio = r.control_rate_hz / r.outer_rate_hz
    if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-9:
        raise fail(RateParams, "outer_rate_hz", "control_rate_hz / outer_rate_hz must be a "
                   f"whole number >= 1, got {ratio:g}")
    for i in range(N_CYLINDERS):
        c = c_all.for_cylinder(i)
        _validate_cylinder(c, r, fail, "" if c is c_all else f" (cylinder {i + 1})")
    c = c_all
    if c.pressure_observer_hz >= r.control_rate_hz / 4.0:
        raise fail(CascadedParams, "pressure_observer_hz",
                   f"pressure observer {c.pressure_observer_hz:g} Hz must stay below a "
                   f"quarter of the control rate ({r.control_rate_hz:g} Hz)")
    if c.friction_observer == "lugre" and c.encoder_observer == "cell":
        raise fail(CascadedParams, "friction_observer",
                   "the LuGre friction observer extends the linear observer; it cannot be "
                   "combined with encoder_observer = \"cell\"")


def _validate_cylinder(c: CascadedParams, r: RateParams, fail: _Fail, which: str) -> None:
    # The cross-checks of the per-cylinder settings of one cylinder (``c`` resolved by
    # :meth:`CascadedParams.for_cylinder`); ``which`` names the cylinder in the message.
    nyquist_outer = r.outer_rate_hz / 2.0
    if c.outer_bandwidth_hz >= nyquist_outer / 2.0:
        raise fail(CascadedParams, "outer_bandwidth_hz",
                   f"outer bandwidth {c.outer_bandwidth_hz:g} Hz{which} must stay below a "
                   f"quarter of the outer rate ({r.outer_rate_hz:g} Hz)")
    if c.observer_bandwidth_hz >= r.control_rate_hz / 4.0:
        raise fail(CascadedParams, "observer_bandwidth_hz",
                   f"observer bandwidth {c.observer_bandwidth_hz:g} Hz{which} must stay below "
                   f"a quarter of the control rate ({r.control_rate_hz:g} Hz)")
    if c.pressure_time_constant_s < 0.25 * r.dt_s:
        raise fail(CascadedParams, "pressure_time_constant_s",
                   f"pressure time constant {c.pressure_time_constant_s * 1e3:g} ms{which} "
                   f"must be at least a quarter of the control period ({r.dt_s * 1e3:g} ms)")
    if c.spool_pole_s > c.pressure_time_constant_s:
        raise fail(CascadedParams, "spool_pole_s",
                   f"spool pole {c.spool_pole_s * 1e3:g} ms{which} must not be slower than "
                   f"the pressure time constant {c.pressure_time_constant_s * 1e3:g} ms")


def parse_controller_toml(text: str, source: str = "<string>") -> ControllerParams:
    """Parse controller settings from TOML text.

    A :class:`ControllerParameterError` names the file and the key (see
    :func:`~tumourmimic.io.toml_schema.parse_settings`).
    """
    return parse_settings(text, source, ControllerParameterError, _parse)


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
        text = shipped_text(PROFILES[profile])
        return parse_controller_toml(text, f"<shipped controller: {profile}>")
    return parse_controller_toml(read_user_text(path, ControllerParameterError), str(path))
