r"""Tuning of the controllers on a plant: the default motion and documented gain searches.

The default motion: Seppenwoolde's model per end-effector axis,

.. math::

    r_k(t) = \frac{b_k}{2} - b_k \cos^{4}\!\left(\frac{\pi t}{\tau} - \varphi_k\right),

``tau`` = 4 s, ``n`` = 2, ``b`` = (LR 2, AP 4, CC 12) mm, AP leading by 0.3 rad
(``phi_AP = -0.3``), centred on the home pose; with :math:`\theta = \pi t/\tau - \varphi`,
:math:`\omega = \pi/\tau`, :math:`c = \cos\theta`, :math:`s = \sin\theta`, the flag is

.. math::

    \frac{d}{dt} c^4 = -4 c^3 s\, \omega, \quad
    \frac{d^2}{dt^2} c^4 = (12 c^2 s^2 - 4 c^4)\, \omega^2, \quad
    \frac{d^3}{dt^3} c^4 = (40 c^3 s - 24 c s^3)\, \omega^3.

The search itself needs a closed loop, which lives in experiment/ (control/ never sees the
twin); it is passed in as ``evaluate(settings) -> rms_mm`` (see
:func:`tumourmimic.experiment.closed_loop.simulate_closed_loop`). :func:`tune_pid` is the
documented PID search: a coarse grid over ``(kp, ki, kd, kv, d, T_D)`` (log-spaced
gains, the dead-band compensation up to the nominal dead zone, the derivative filter),
then Nelder-Mead over ``log(kp), log(ki), log(kd), log(kv), d, log(T_D)`` from the best
grid points, minimising the 3D end-effector RMS error after the settling time.
:func:`tune_cascaded` does the same over the cascaded controller's three bandwidths
(outer, observer, pressure time constant) and the outer damping ratio.

Valve activity. A search for the lowest RMS alone drives both controllers to gains at
which the valves chatter (inputs swinging across the whole range every few samples); no
proportional valve would survive that. Both controllers are therefore tuned under one
common limit on the valve activity :math:`a = \max_j \overline{|\Delta u|}_j` (the
largest mean ``|u_k - u_{k-1}|`` over the six valves, see
:mod:`tumourmimic.report.valve_activity`), with :func:`activity_penalised`:

.. math::

    J = \mathrm{RMS} + w \max\left(0, \frac{a}{a_{max}} - 1\right),

``w`` = 10 mm, so that any setting beyond the limit loses against every setting within it.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from tumourmimic.control.parameters import ControllerParams
from tumourmimic.errors import ControllerParameterError

DEFAULT_PERIOD_S = 4.0
DEFAULT_AMPLITUDE_M = (2.0e-3, 4.0e-3, 12.0e-3)
DEFAULT_PHASE_RAD = (0.0, -0.3, 0.0)
#: The first breathing period is not judged (start-up transient of observer and integral).
DEFAULT_SETTLE_S = DEFAULT_PERIOD_S


def default_motion_flag(t_s: np.ndarray, period_s: float = DEFAULT_PERIOD_S,
                        amplitude_m: Sequence[float] = DEFAULT_AMPLITUDE_M,
                        phase_rad: Sequence[float] = DEFAULT_PHASE_RAD) -> np.ndarray:
    """End-effector flag of the default motion (module docstring), shape (4, N, 3), m.

    Parameters
    ----------
    t_s : ndarray, shape (N,), s
    period_s : float, s, ``tau``
    amplitude_m : 3 floats, m, peak-to-peak ``b`` per axis (LR, AP, CC)
    phase_rad : 3 floats, rad, ``phi`` per axis (negative leads)
    """
    t = np.asarray(t_s, dtype=float)
    w = math.pi / period_s
    out = np.empty((4, t.size, 3))
    for k in range(3):
        th = w * t - phase_rad[k]
        c, s = np.cos(th), np.sin(th)
        b = amplitude_m[k]
        out[0, :, k] = 0.5 * b - b * c**4
        out[1, :, k] = b * 4.0 * c**3 * s * w
        out[2, :, k] = -b * (12.0 * c**2 * s**2 - 4.0 * c**4) * w**2
        out[3, :, k] = -b * (40.0 * c**3 * s - 24.0 * c * s**3) * w**3
    return out


@dataclass
class SearchLog:
    """Every evaluated point of a search: the parameters and the RMS error, mm."""

    names: tuple[str, ...]
    points: list[tuple[float, ...]] = field(default_factory=list)
    rms_mm: list[float] = field(default_factory=list)

    def add(self, point: Sequence[float], rms: float) -> None:
        self.points.append(tuple(float(v) for v in point))
        self.rms_mm.append(float(rms))

    def best(self) -> tuple[tuple[float, ...], float]:
        """The best point and its RMS."""
        i = int(np.nanargmin(np.asarray(self.rms_mm)))
        return self.points[i], self.rms_mm[i]

    def table(self, top: int = 10) -> str:
        """The ``top`` best points as a text table."""
        order = np.argsort(np.asarray(self.rms_mm))[:top]
        head = "  ".join(f"{n:>12s}" for n in self.names) + "       rms_mm"
        rows = ["  ".join(f"{v:12.5g}" for v in self.points[i]) + f"  {self.rms_mm[i]:11.5f}"
                for i in order]
        return "\n".join([head, *rows])


Evaluate = Callable[[ControllerParams], float]


def _safe(evaluate: Evaluate, settings: ControllerParams) -> float:
    rms = evaluate(settings)
    return rms if math.isfinite(rms) else 1e3


def activity_penalised(run: Callable[[ControllerParams], tuple[float, float]],
                       limit: float, weight_mm: float = 10.0) -> Evaluate:
    """``evaluate(settings) -> J`` of the module docstring from ``run``.

    Parameters
    ----------
    run : callable
        ``run(settings) -> (rms_mm, activity)`` on the plant and the motion to tune for;
        ``activity`` the worst valve's mean ``|u_k - u_{k-1}|``.
    limit : float, ``a_max``
    weight_mm : float, mm, ``w``
    """

    def evaluate(settings: ControllerParams) -> float:
        rms, act = run(settings)
        if not (math.isfinite(rms) and math.isfinite(act)):
            return math.inf
        return rms + weight_mm * max(0.0, act / limit - 1.0)

    return evaluate


def tune_pid(evaluate: Evaluate, base: ControllerParams, *,
             kp_grid: Sequence[float] = (100.0, 250.0, 600.0, 1500.0),
             ki_grid: Sequence[float] = (0.0, 30.0, 300.0),
             kd_grid: Sequence[float] = (3.0, 10.0, 30.0, 60.0),
             kv_grid: Sequence[float] = (1.0, 3.0),
             deadband_grid: Sequence[float] = (0.0, 0.03, 0.06),
             filter_ms_grid: Sequence[float] = (1.5, 5.0, 15.0),
             deadband_width: float = 0.1,
             n_starts: int = 3, max_evals: int = 100,
             log: Callable[[str], None] | None = None) -> tuple[ControllerParams, SearchLog]:
    """Search the PID gains (same gains on all cylinders) for the lowest RMS error.

    Stage 1: every combination of the grids (``kp`` 1/m, ``ki`` 1/(m s), ``kd`` s/m,
    ``kv`` s/m, dead-band compensation ``d``, derivative filter ``T_D`` ms). Stage 2:
    Nelder-Mead from the ``n_starts`` best grid points over
    ``(ln kp, ln(ki + 1), ln(kd + 1e-3), ln kv, d, ln T_D)``, at most ``max_evals``
    evaluations each. The dead-band compensation is continuous, with a linear band of
    width ``deadband_width`` (the PID's counterpart of the cascaded controller's
    continuous valve inverse).

    Parameters
    ----------
    evaluate : callable
        ``evaluate(settings) -> rms_mm`` on the plant and the motion to tune for.
    base : ControllerParams
        Settings whose ``[pid]`` gains are searched (the rest is kept).

    Returns
    -------
    best : ControllerParams
    log : SearchLog
        All evaluated points (kp, ki, kd, kv, d, T_D ms) with their RMS.
    """
    names = ("kp_per_m", "ki_per_m_s", "kd_s_per_m", "kv_s_per_m", "deadband", "filter_ms")
    rec = SearchLog(names)

    def settings_of(kp: float, ki: float, kdv: float, kv: float, d: float,
                    td: float) -> ControllerParams:
        return base.with_pid(kp_per_m=(kp,) * 3, ki_per_m_s=(ki,) * 3, kd_s_per_m=(kdv,) * 3,
                             kv_s_per_m=(kv,) * 3, deadband_compensation=(d,) * 3,
                             derivative_filter_s=td * 1e-3, deadband_width=deadband_width)

    def run(point: Sequence[float]) -> float:
        rms = _safe(evaluate, settings_of(*point))
        rec.add(point, rms)
        if log is not None:
            log("pid " + " ".join(f"{n}={v:.4g}" for n, v in zip(names, point, strict=True))
                + f" -> {rms:.4f} mm")
        return rms

    for point in itertools.product(kp_grid, ki_grid, kd_grid, kv_grid, deadband_grid,
                                   filter_ms_grid):
        run(point)

    def to_point(z: np.ndarray) -> tuple[float, ...]:
        return (math.exp(z[0]), max(0.0, math.exp(z[1]) - 1.0),
                max(0.0, math.exp(z[2]) - 1e-3), math.exp(z[3]), min(0.5, max(0.0, z[4])),
                math.exp(z[5]))

    order = np.argsort(np.asarray(rec.rms_mm))[:n_starts]
    starts = [rec.points[i] for i in order]
    for kp, ki, kdv, kv, d, td in starts:
        z0 = np.array([math.log(kp), math.log(ki + 1.0), math.log(kdv + 1e-3), math.log(kv), d,
                       math.log(td)])
        steps = (0.4, 0.4, 0.4, 0.4, 0.01, 0.3)
        simplex = [z0] + [z0 + np.eye(6)[j] * steps[j] for j in range(6)]
        minimize(lambda z: run(to_point(z)), z0, method="Nelder-Mead",
                 options={"maxfev": max_evals, "initial_simplex": np.array(simplex),
                          "xatol": 1e-3, "fatol": 1e-4})
    best, _ = rec.best()
    return settings_of(*best), rec


def tune_cascaded(evaluate: Evaluate, base: ControllerParams, *,
                  outer_hz: Sequence[float] = (10.0, 20.0, 35.0),
                  observer_hz: Sequence[float] = (40.0, 80.0, 150.0),
                  pressure_ms: Sequence[float] = (1.0, 2.5, 6.0),
                  damping: Sequence[float] = (0.8, 1.05, 1.3),
                  spool_fraction: Sequence[float] = (0.2, 0.5, 1.0),
                  n_starts: int = 3, max_evals: int = 100,
                  log: Callable[[str], None] | None = None
                  ) -> tuple[ControllerParams, SearchLog]:
    """Grid, then Nelder-Mead, over (outer Hz, observer Hz, pressure ms, damping, spool).

    Same structure and effort as :func:`tune_pid`: every combination of the grids, then
    Nelder-Mead from the ``n_starts`` best grid points over the logarithms of the three
    bandwidths, the damping ratio and the spool pole as a fraction of the pressure time
    constant (``tau_c = phi T_p``, ``phi`` in (0, 1]), at most ``max_evals`` evaluations
    each. The other settings (valve-inverse band, pressure observer ...) come from
    ``base``. A setting the validation refuses (for instance an outer bandwidth above a
    quarter of the outer rate) counts as 1 m.
    """
    names = ("outer_hz", "observer_hz", "pressure_ms", "damping", "spool_fraction")
    rec = SearchLog(names)

    def settings_of(fo: float, fobs: float, tp: float, zeta: float,
                    phi: float) -> ControllerParams:
        return base.with_cascaded(outer_bandwidth_hz=fo, observer_bandwidth_hz=fobs,
                                  pressure_time_constant_s=tp * 1e-3,
                                  spool_pole_s=min(1.0, phi) * tp * 1e-3,
                                  outer_damping=zeta)

    def run(point: Sequence[float]) -> float:
        try:
            rms = _safe(evaluate, settings_of(*point))
        except ControllerParameterError:
            rms = 1e3
        rec.add(point, rms)
        if log is not None:
            log("cascaded " + " ".join(f"{n}={v:.4g}"
                                       for n, v in zip(names, point, strict=True))
                + f" -> {rms:.4f} mm")
        return rms

    for point in itertools.product(outer_hz, observer_hz, pressure_ms, damping,
                                   spool_fraction):
        run(point)
    order = np.argsort(np.asarray(rec.rms_mm))[:n_starts]
    for start in [rec.points[i] for i in order]:
        z0 = np.log(np.asarray(start))
        simplex = [z0] + [z0 + np.eye(5)[j] * 0.2 for j in range(5)]
        minimize(lambda z: run(tuple(np.minimum(np.exp(z), [1e9] * 4 + [1.0]))), z0,
                 method="Nelder-Mead",
                 options={"maxfev": max_evals, "initial_simplex": np.array(simplex),
                          "xatol": 1e-3, "fatol": 1e-4})
    best, _ = rec.best()
    return settings_of(*best), rec
