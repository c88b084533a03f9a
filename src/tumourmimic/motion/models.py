r"""Analytic breathing models: the Lujan/Seppenwoolde model and the phantom waveform library.

Every model here is an :class:`AnalyticModel` (an endless
:class:`~tumourmimic.motion.trajectory.Motion`) whose flag
(position, velocity, acceleration, jerk per axis LR, AP, CC, in mm) is computed in closed
form, with no numerical differentiation.

Conventions shared by all models
--------------------------------
* **Amplitude** ``b_k`` is peak-to-peak, mm.
* **Phase** ``phi_k`` enters the argument as in the Lujan equation,
  :math:`\pi t/\tau - \varphi_k`: a phase of :math:`\pi` rad is one whole cycle, and a
  positive phase *delays* axis k by :math:`\varphi_k \tau / \pi` seconds. An axis
  *leads* when its phase is negative.
* **Offset** ``o_k`` is the middle of the excursion: without variation, axis k moves
  between :math:`o_k - b_k/2` and :math:`o_k + b_k/2`, so the default motion is centred
  on 0.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import brentq

from tumourmimic.errors import MotionParameterError
from tumourmimic.flags import chain, leibniz, smoothstep, smoothstep_integral
from tumourmimic.motion._calculus import cos_power_flag, sine_flag
from tumourmimic.motion.trajectory import Motion, as_times

#: Names accepted by :func:`make_model` (and the CLI's SOURCE).
MODEL_NAMES: tuple[str, ...] = (
    "seppenwoolde",
    "sin",
    "cos4",
    "cos6",
    "sawtooth",
    "sharkfin",
    "hysteresis3d",
)
WAVEFORM_SHAPES: tuple[str, ...] = MODEL_NAMES[1:]

DEFAULT_PERIOD_S = 4.0
DEFAULT_SHAPE_N = 2.0
DEFAULT_AMPLITUDE_MM: tuple[float, float, float] = (2.0, 4.0, 12.0)
#: AP leads CC by 0.3 rad (0.38 s at tau = 4 s); negative because phases delay.
DEFAULT_PHASE_RAD: tuple[float, float, float] = (0.0, -0.3, 0.0)
#: hysteresis3d: LR lags and AP leads CC by 0.5 rad, opening loops in LR-CC and AP-CC.
HYSTERESIS_PHASE_RAD: tuple[float, float, float] = (0.5, -0.5, 0.0)
DEFAULT_OFFSET_MM: tuple[float, float, float] = (0.0, 0.0, 0.0)

#: Sawtooth: the fast fall occupies this fraction of the cycle (0.8 s at 4 s).
SAWTOOTH_FALL_FRACTION = 0.2
#: Shark-fin: the square wave driving the RC response switches over this cycle fraction.
SHARKFIN_EDGE_FRACTION = 0.05
#: Shark-fin: RC rate, 1/cycle (time constant 1/8 of the cycle: 0.5 s at 4 s).
SHARKFIN_RATE_PER_CYCLE = 8.0

#: Knot spacing of the random baseline drift, s.
DRIFT_KNOT_S = 20.0
_PERIOD_RANGE_S = (0.5, 60.0)
_CARDIAC_RANGE_HZ = (0.5, 3.0)
_MAX_VARIATION = 0.25
_BLOCK = 64
_STREAM_PERIOD, _STREAM_AMPLITUDE, _STREAM_DRIFT = 1, 2, 3


# --------------------------------------------------------------------------- validation


def _triple(value: ArrayLike, name: str, *, nonnegative: bool = False) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise MotionParameterError(
            f"expected three numbers (LR, AP, CC), got {value!r}", source=name
        ) from None
    if arr.size != 3:
        raise MotionParameterError(
            f"expected three numbers (LR, AP, CC), got {arr.size}", source=name
        )
    if not np.all(np.isfinite(arr)):
        raise MotionParameterError("values must be finite numbers", source=name)
    if nonnegative and np.any(arr < 0):
        raise MotionParameterError(
            f"values must be >= 0 (peak-to-peak, mm), got {tuple(arr.tolist())}", source=name
        )
    return tuple(float(v) for v in arr)


def _numbers_text(values: Sequence[float]) -> str:
    return ",".join(f"{v:g}" for v in values)


def _amplitude_phase_text(amplitude_mm: Sequence[float], phase_rad: Sequence[float]) -> str:
    """The part of a model's description that gives ``b`` and ``phi`` per axis."""
    return f"b=({_numbers_text(amplitude_mm)}) mm phi=({_numbers_text(phase_rad)}) rad"


def _offset_text(offset_mm: Sequence[float]) -> str:
    """`` offset=(...) mm``, or nothing for a motion about home."""
    return f" offset=({_numbers_text(offset_mm)}) mm" if any(offset_mm) else ""


def _number(value: object) -> float:
    """``value`` as a float, or NaN when it is not a real number (NaN fails every check)."""
    if isinstance(value, bool):
        return math.nan
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def _period(value: float, name: str = "tau_s") -> float:
    lo, hi = _PERIOD_RANGE_S
    value = _number(value)
    if not (math.isfinite(value) and lo <= value <= hi):
        raise MotionParameterError(
            f"the breathing period must lie in [{lo:g}, {hi:g}] s, got {value}", source=name
        )
    return float(value)


def _shape_n(value: float, name: str = "shape_n") -> float:
    value = _number(value)
    if not (math.isfinite(value) and (value == 1 or 1.5 <= value <= 20)):
        raise MotionParameterError(
            "the shape n of cos^(2n) must be 1 or lie in [1.5, 20] (for 1 < n < 1.5 the "
            f"jerk is unbounded at the exhale rest), got {value}",
            source=name,
        )
    return float(value)


def _variation(value: float, name: str) -> float:
    value = _number(value)
    if not (math.isfinite(value) and 0 <= value <= _MAX_VARIATION):
        raise MotionParameterError(
            f"the relative variation must lie in [0, {_MAX_VARIATION}], got {value}",
            source=name,
        )
    return float(value)


# ------------------------------------------------------------- seeded smooth knot series


def _normals(seed: int, stream: int, count: int, width: int) -> np.ndarray:
    """Standard normals, shape (count, width), that depend only on (seed, stream, index).

    They are drawn in blocks keyed by the block number, so a longer horizon never changes
    the values of a shorter one: the same seed gives the same breathing whatever
    duration is sampled.
    """
    blocks = [
        np.random.default_rng([seed, stream, b]).standard_normal((_BLOCK, width))
        for b in range(count // _BLOCK + 1)
    ]
    return np.concatenate(blocks)[:count]


def _knot_flag(t: np.ndarray, h: float, values: np.ndarray) -> np.ndarray:
    r"""Values at knots :math:`t_i = i h` joined by the C3 smoothstep, with derivatives.

    .. math:: v(t) = v_i + (v_{i+1} - v_i)\, S\!\left(t/h - i\right), \quad ih \le t < (i+1)h

    and :math:`v = v_0` for :math:`t < 0`. ``values`` has shape (M, ...) with
    M > max(t)/h + 1. Returns shape (4, N, ...).
    """
    pos = t / h
    i = np.clip(np.floor(pos).astype(np.int64), 0, values.shape[0] - 2)
    x = pos - i
    s = smoothstep(x)
    v0 = values[i]
    dv = values[i + 1] - v0
    extra = (slice(None),) + (None,) * (values.ndim - 1)
    out = np.empty((4, *v0.shape))
    out[0] = v0 + dv * s[0][extra]
    for j in range(1, 4):
        out[j] = dv * (s[j] / h**j)[extra]
    return out


def _knot_integral(t: np.ndarray, h: float, values: np.ndarray) -> np.ndarray:
    r"""Exact :math:`\int_0^t v` of :func:`_knot_flag` for 1-D ``values``.

    Each whole interval contributes :math:`h (v_i + v_{i+1})/2` because
    :math:`\int_0^1 S = 1/2`; for :math:`t < 0` the integral is :math:`v_0 t`.
    """
    cum = np.concatenate([[0.0], np.cumsum(h * 0.5 * (values[:-1] + values[1:]))])
    pos = t / h
    i = np.clip(np.floor(pos).astype(np.int64), 0, values.size - 2)
    x = np.clip(pos - i, 0.0, None)
    partial = h * (values[i] * x + (values[i + 1] - values[i]) * smoothstep_integral(x))
    return np.where(t < 0, values[0] * t, cum[i] + partial)


class AnalyticModel(Motion):
    """A breathing model in closed form: defined at every instant, so it has no end.

    The base of the models here; each gives its :attr:`period_s` (``None`` when irregular).
    """

    @property
    def duration_s(self) -> None:
        return None


# ------------------------------------------------------------------- Seppenwoolde model


@dataclass(frozen=True)
class SeppenwooldeModel(AnalyticModel):
    r"""Lujan/Seppenwoolde breathing model, per axis, with optional irregularity.

    Ideal form (no variation, drift or cardiac part), for axis k:

    .. math::

        r_k(t) = r_{0,k} - b_k \cos^{2n}\!\left(\frac{\pi t}{\tau} - \varphi_k\right),
        \qquad r_{0,k} = o_k + b_k / 2

    so that axis k moves between :math:`o_k - b_k/2` (inhale, cosine at +-1) and
    :math:`o_k + b_k/2` (exhale rest, cosine at 0): the default motion is centred on 0.
    For real n the power is taken of :math:`|\cos|`, which equals the cosine power for
    integer n.

    Full form:

    .. math::

        r_k(t) = o_k + \frac{b_k}{2} - A(t)\, b_k \left|\cos\!\left(\theta(t)
        - \varphi_k\right)\right|^{2n} + d_k(t) + \frac{c_k}{2}\sin(2\pi f_c t)

    * :math:`\theta(t) = \pi \int_0^t \nu(s)\,ds`, the breathing phase (pi per cycle).
      The breathing frequency :math:`\nu(t)` takes the value :math:`1/\tau_i` at the
      nominal cycle starts :math:`t_i = i\tau` and is joined between them by the C3
      smoothstep :math:`S(x) = 35x^4 - 84x^5 + 70x^6 - 20x^7`; its integral is exact, so
      the cycle length varies smoothly and the jerk stays continuous.
      :math:`\tau_i = \tau (1 + \sigma_\tau z_i)`, clipped to
      :math:`[\max(0.25, 1 - 3\sigma_\tau), 1 + 3\sigma_\tau]\,\tau`.
    * :math:`A(t)`: per-cycle amplitude factors :math:`A_i = 1 + \sigma_A z_i` (clipped
      to :math:`1 \pm 3\sigma_A`, at least 0) at the same knots, joined the same way. It
      scales the inhale excursion: the exhale position :math:`o_k + b_k/2` stays put,
      as it does in patients.
    * :math:`d_k(t)`: baseline drift, a random walk with knots every
      :data:`DRIFT_KNOT_S` = 20 s whose RMS change per minute is ``drift_mm_per_min``,
      joined by the smoothstep (starts at 0).
    * The cardiac part has peak-to-peak amplitude :math:`c_k` and frequency :math:`f_c`.

    All random numbers :math:`z_i` come from ``numpy.random.default_rng`` seeded with
    ``seed`` (a separate stream per quantity), so a seed reproduces the motion exactly.
    Derivatives up to jerk are analytic (chain and product rules, see
    :func:`~tumourmimic.motion._calculus.cos_power_flag`).

    Parameters
    ----------
    tau_s : float
        Breathing period :math:`\tau`, s, in [0.5, 60].
    shape_n : float
        Shape n of :math:`\cos^{2n}`: 1 is sinusoidal, 2-3 typical lung with a longer
        exhale rest. Must be 1 or in [1.5, 20] (jerk bounded).
    amplitude_mm : (3,) float
        Peak-to-peak amplitude :math:`b_k` per axis (LR, AP, CC), mm.
    phase_rad : (3,) float
        Phase :math:`\varphi_k` per axis, rad; positive delays. Default AP leads CC by
        0.3 rad.
    offset_mm : (3,) float
        Middle of the excursion :math:`o_k` per axis, mm.
    amplitude_variation, period_variation : float
        Relative cycle-to-cycle standard deviations :math:`\sigma_A, \sigma_\tau`, in
        [0, 0.25].
    drift_mm_per_min : (3,) float
        RMS baseline change per minute per axis, mm.
    cardiac_mm : (3,) float
        Peak-to-peak cardiac amplitude per axis, mm (about 1 mm when used).
    cardiac_hz : float
        Cardiac frequency :math:`f_c`, Hz, in [0.5, 3] (typically 1-1.3).
    seed : int
        Seed of the random generator.
    """

    tau_s: float = DEFAULT_PERIOD_S
    shape_n: float = DEFAULT_SHAPE_N
    amplitude_mm: tuple[float, float, float] = DEFAULT_AMPLITUDE_MM
    phase_rad: tuple[float, float, float] = DEFAULT_PHASE_RAD
    offset_mm: tuple[float, float, float] = DEFAULT_OFFSET_MM
    amplitude_variation: float = 0.0
    period_variation: float = 0.0
    drift_mm_per_min: tuple[float, float, float] = (0.0, 0.0, 0.0)
    cardiac_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    cardiac_hz: float = 1.2
    seed: int = 0

    def __post_init__(self) -> None:
        def put(name: str, value: object) -> None:
            object.__setattr__(self, name, value)

        put("tau_s", _period(self.tau_s))
        put("shape_n", _shape_n(self.shape_n))
        put("amplitude_mm", _triple(self.amplitude_mm, "amplitude_mm", nonnegative=True))
        put("phase_rad", _triple(self.phase_rad, "phase_rad"))
        put("offset_mm", _triple(self.offset_mm, "offset_mm"))
        put("amplitude_variation", _variation(self.amplitude_variation, "amplitude_variation"))
        put("period_variation", _variation(self.period_variation, "period_variation"))
        put(
            "drift_mm_per_min",
            _triple(self.drift_mm_per_min, "drift_mm_per_min", nonnegative=True),
        )
        put("cardiac_mm", _triple(self.cardiac_mm, "cardiac_mm", nonnegative=True))
        lo, hi = _CARDIAC_RANGE_HZ
        put("cardiac_hz", _number(self.cardiac_hz))
        if not (math.isfinite(self.cardiac_hz) and lo <= self.cardiac_hz <= hi):
            raise MotionParameterError(
                f"the cardiac frequency must lie in [{lo:g}, {hi:g}] Hz, got {self.cardiac_hz}",
                source="cardiac_hz",
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise MotionParameterError(
                f"the seed must be an integer, got {self.seed!r}", source="seed"
            )
        if self.seed < 0:
            raise MotionParameterError(f"the seed must be >= 0, got {self.seed}", source="seed")

    # -- Motion interface
    @property
    def period_s(self) -> float | None:
        regular = (
            self.amplitude_variation == 0
            and self.period_variation == 0
            and not any(self.drift_mm_per_min)
            and not any(self.cardiac_mm)
        )
        return self.tau_s if regular else None

    @property
    def description(self) -> str:
        text = (f"seppenwoolde tau={self.tau_s:g} s n={self.shape_n:g} "
                f"{_amplitude_phase_text(self.amplitude_mm, self.phase_rad)}")
        text += _offset_text(self.offset_mm)
        if self.period_s is None:
            text += (
                f" irregular(sA={self.amplitude_variation:g}, stau={self.period_variation:g},"
                f" drift={max(self.drift_mm_per_min):g} mm/min,"
                f" cardiac={max(self.cardiac_mm):g} mm @ {self.cardiac_hz:g} Hz,"
                f" seed={self.seed})"
            )
        return text

    def flag_at(self, t_s: ArrayLike) -> np.ndarray:
        """Flag (4, N, 3) in mm, mm/s, mm/s^2, mm/s^3; see the class docstring."""
        t = as_times(t_s)
        n_knots = math.floor(max(float(t.max()), 0.0) / self.tau_s) + 3
        theta = self._phase_flag(t, n_knots)
        amp = self._amplitude_flag(t, n_knots)
        x = theta[0][:, None] - np.asarray(self.phase_rad)[None, :]
        g = cos_power_flag(x, 2.0 * self.shape_n)
        shape = leibniz(amp[:, :, None], chain(g, theta[:, :, None]))
        b = np.asarray(self.amplitude_mm)
        flag = -b * shape
        flag[0] += np.asarray(self.offset_mm) + 0.5 * b
        if any(self.drift_mm_per_min):
            flag += self._drift_flag(t)
        if any(self.cardiac_mm):
            w = 2.0 * math.pi * self.cardiac_hz
            sf = sine_flag(w * t)
            half = 0.5 * np.asarray(self.cardiac_mm)
            for j in range(4):
                flag[j] += (w**j * sf[j])[:, None] * half
        return flag

    # -- the irregular parts
    def _phase_flag(self, t: np.ndarray, n_knots: int) -> np.ndarray:
        if self.period_variation == 0:
            w = math.pi / self.tau_s
            return np.stack([w * t, np.full_like(t, w), np.zeros_like(t), np.zeros_like(t)])
        s = self.period_variation
        z = _normals(self.seed, _STREAM_PERIOD, n_knots, 1)[:, 0]
        factor = np.clip(1.0 + s * z, max(0.25, 1.0 - 3.0 * s), 1.0 + 3.0 * s)
        nu = 1.0 / (self.tau_s * factor)
        nu_flag = _knot_flag(t, self.tau_s, nu)
        theta = math.pi * _knot_integral(t, self.tau_s, nu)
        return np.stack([theta, math.pi * nu_flag[0], math.pi * nu_flag[1], math.pi * nu_flag[2]])

    def _amplitude_flag(self, t: np.ndarray, n_knots: int) -> np.ndarray:
        if self.amplitude_variation == 0:
            return np.stack([np.ones_like(t), *(np.zeros_like(t) for _ in range(3))])
        s = self.amplitude_variation
        z = _normals(self.seed, _STREAM_AMPLITUDE, n_knots, 1)[:, 0]
        factor = np.clip(1.0 + s * z, max(0.0, 1.0 - 3.0 * s), 1.0 + 3.0 * s)
        return _knot_flag(t, self.tau_s, factor)

    def _drift_flag(self, t: np.ndarray) -> np.ndarray:
        n = math.floor(max(float(t.max()), 0.0) / DRIFT_KNOT_S) + 3
        steps = _normals(self.seed, _STREAM_DRIFT, n, 3)
        steps *= np.asarray(self.drift_mm_per_min) * math.sqrt(DRIFT_KNOT_S / 60.0)
        steps[0] = 0.0
        return _knot_flag(t, DRIFT_KNOT_S, np.cumsum(steps, axis=0))


# --------------------------------------------------------------------- unit waveforms
#
# Each returns the flag (4, N) of a unit-period shape w(u) with range exactly [-1/2, 1/2]
# and its derivatives with respect to u (cycles).


def _unit_sin(u: np.ndarray) -> np.ndarray:
    w = 2.0 * math.pi
    sf = sine_flag(w * u)
    return np.stack([0.5 * w**j * sf[j] for j in range(4)])


def _unit_cos2n(u: np.ndarray, n: float) -> np.ndarray:
    g = cos_power_flag(math.pi * u, 2.0 * n)
    return np.stack([0.5 - g[0], -math.pi * g[1], -(math.pi**2) * g[2], -(math.pi**3) * g[3]])


def _sawtooth_raw(u: np.ndarray, eps: float) -> np.ndarray:
    # Linear rise u minus a smoothstep fall over the last eps of the cycle: equivalent to
    # convolving the ideal sawtooth with the C2 kernel S'(x)/eps, hence C3.
    up = np.mod(u, 1.0)
    s = smoothstep((up - (1.0 - eps)) / eps)
    return np.stack([up - s[0], 1.0 - s[1] / eps, -s[2] / eps**2, -s[3] / eps**3])


@functools.lru_cache(maxsize=8)
def _sawtooth_norm(eps: float) -> tuple[float, float]:
    # Extremes where S'(x) = 140 q^3 = eps with q = x (1 - x): closed form.
    q = (eps / 140.0) ** (1.0 / 3.0)
    root = math.sqrt(1.0 - 4.0 * q)
    xs = np.array([(1.0 - root) / 2.0, (1.0 + root) / 2.0])
    y = _sawtooth_raw(1.0 - eps + eps * xs, eps)[0]
    return float(0.5 * (y[0] + y[1])), float(y[0] - y[1])


@functools.lru_cache(maxsize=8)
def _exp_smoothstep_poly(alpha: float) -> np.polynomial.Polynomial:
    r"""Polynomial in X equal to :math:`\int_0^X e^{\alpha x} S(x) dx` for 0 <= X <= 1.

    :math:`e^{\alpha x} = \sum_m (\alpha x)^m / m!` times the degree-7 smoothstep,
    integrated term by term. With :math:`|\alpha| \le 1` the 25 terms kept leave a tail
    below :math:`1/25!`, far under rounding; the closed form by repeated integration by
    parts would instead cancel badly for small alpha.
    """
    smooth = np.polynomial.Polynomial(np.array([0, 0, 0, 0, 35, -84, 70, -20], dtype=float))
    series = np.polynomial.Polynomial([alpha**m / math.factorial(m) for m in range(25)])
    return (series * smooth).integ()


def _exp_smoothstep_integral(x_end: np.ndarray, alpha: float) -> np.ndarray:
    r""":math:`\int_0^X e^{\alpha x} S(x) dx` for 0 <= X <= 1 (:func:`_exp_smoothstep_poly`)."""
    return _exp_smoothstep_poly(alpha)(np.asarray(x_end, dtype=float))


def _sharkfin_raw(u: np.ndarray, eps: float, k: float) -> np.ndarray:
    r"""Periodic response of :math:`y' = k(\tilde s(u) - y)` to a smooth square wave.

    :math:`\tilde s` rises by a smoothstep over :math:`[0, \epsilon]`, holds 1 until
    1/2, falls over :math:`[1/2, 1/2 + \epsilon]` and holds 0 (C3). The response is
    :math:`y = e^{-ku}(y_0 + k J(u))`, :math:`J = \int_0^u e^{kv} \tilde s(v) dv` in
    closed form per piece; derivatives follow exactly from the ODE.
    """
    up = np.mod(u, 1.0)
    a = k * eps

    def jay(v: np.ndarray) -> np.ndarray:
        rise = eps * _exp_smoothstep_integral(np.clip(v / eps, 0.0, 1.0), a)
        hold = (np.exp(k * np.clip(v, eps, 0.5)) - math.exp(k * eps)) / k
        vc = np.clip(v, 0.5, 0.5 + eps)
        fall = (np.exp(k * vc) - math.exp(0.5 * k)) / k - eps * math.exp(
            0.5 * k
        ) * _exp_smoothstep_integral((vc - 0.5) / eps, a)
        return rise + hold + fall

    y0 = k * math.exp(-k) * float(jay(np.array([1.0]))[0]) / (1.0 - math.exp(-k))
    y = np.exp(-k * up) * (y0 + k * jay(up))
    sq = smoothstep(up / eps) - smoothstep((up - 0.5) / eps)
    for j in (1, 2, 3):
        sq[j] /= eps**j
    y1 = k * (sq[0] - y)
    y2 = k * (sq[1] - y1)
    y3 = k * (sq[2] - y2)
    return np.stack([y, y1, y2, y3])


@functools.lru_cache(maxsize=8)
def _sharkfin_norm(eps: float, k: float) -> tuple[float, float]:
    def slope(v: float) -> float:
        return float(_sharkfin_raw(np.array([v]), eps, k)[1, 0])

    u_min = brentq(slope, 0.0, eps, xtol=1e-15)
    u_max = brentq(slope, 0.5, 0.5 + eps, xtol=1e-15)
    y = _sharkfin_raw(np.array([u_min, u_max]), eps, k)[0]
    return float(0.5 * (y[0] + y[1])), float(y[1] - y[0])


def unit_waveform(shape: str, u: ArrayLike, shape_n: float = 1.0) -> np.ndarray:
    r"""Unit waveform :math:`w(u)` (period 1, range [-1/2, 1/2]) and its u-derivatives.

    * ``sin``: :math:`w = \tfrac12 \sin 2\pi u`
    * ``cos4``, ``cos6``, ``hysteresis3d``: :math:`w = \tfrac12 - |\cos \pi u|^{2n}` with
      n = 2, 3 and ``shape_n`` (default 1, a sinusoid) respectively; the Lujan shape.
    * ``sawtooth``: slow linear rise, then a fall over the last
      :data:`SAWTOOTH_FALL_FRACTION` (20 %) of the cycle shaped by the C3 smoothstep,
      :math:`y = u - S((u - 0.8)/0.2)`. This is the ideal sawtooth convolved with the C2
      kernel :math:`S'(x)/0.2`: C3, with the kinks rounded over 20 % of the cycle.
    * ``sharkfin``: the RC response :math:`y' = k(\tilde s - y)`, k = 8 per cycle, to a
      square wave whose edges are smoothsteps over 5 % of the cycle
      (:data:`SHARKFIN_EDGE_FRACTION`): a fast, exponentially slowing rise during the
      first half cycle and the mirror-image fall in the second. C4; computed in closed
      form (exponentials and a power series summed to rounding).

    Both smoothed shapes are shifted and scaled so the range is exactly [-1/2, 1/2].

    Parameters
    ----------
    shape : str
        One of :data:`WAVEFORM_SHAPES`.
    u : array-like, shape (N,)
        Phase in cycles.
    shape_n : float
        n of ``hysteresis3d``.

    Returns
    -------
    ndarray, shape (4, N)
        :math:`w, dw/du, d^2w/du^2, d^3w/du^3`.
    """
    u = np.asarray(u, dtype=float)
    if shape == "sin":
        return _unit_sin(u)
    if shape in ("cos4", "cos6", "hysteresis3d"):
        n = {"cos4": 2.0, "cos6": 3.0}.get(shape, shape_n)
        return _unit_cos2n(u, n)
    if shape == "sawtooth":
        mid, pp = _sawtooth_norm(SAWTOOTH_FALL_FRACTION)
        raw = _sawtooth_raw(u, SAWTOOTH_FALL_FRACTION)
    elif shape == "sharkfin":
        mid, pp = _sharkfin_norm(SHARKFIN_EDGE_FRACTION, SHARKFIN_RATE_PER_CYCLE)
        raw = _sharkfin_raw(u, SHARKFIN_EDGE_FRACTION, SHARKFIN_RATE_PER_CYCLE)
    else:
        raise MotionParameterError(
            f"unknown waveform {shape!r}; known: {', '.join(WAVEFORM_SHAPES)}", source="shape"
        )
    raw[0] -= mid
    return raw / pp


@dataclass(frozen=True)
class Waveform(AnalyticModel):
    r"""A periodic phantom waveform per axis, from the library commercial phantoms ship.

    .. math::

        r_k(t) = o_k + b_k\, w\!\left(\frac{t}{\tau} - \frac{\varphi_k}{\pi}\right),
        \qquad r_k^{(j)}(t) = \frac{b_k}{\tau^j}\, w^{(j)}(\cdot)

    with the unit shape :math:`w` of :func:`unit_waveform` (range [-1/2, 1/2]). ``cos4``
    and ``cos6`` are exactly :class:`SeppenwooldeModel` with n = 2, 3 and the same
    conventions (a phase of pi rad is a whole cycle; positive delays).

    Parameters
    ----------
    shape : str
        ``sin``, ``cos4``, ``cos6``, ``sawtooth``, ``sharkfin`` or ``hysteresis3d``.
    tau_s : float
        Period :math:`\tau`, s, in [0.5, 60].
    amplitude_mm : (3,) float
        Peak-to-peak amplitude per axis (LR, AP, CC), mm.
    phase_rad : (3,) float, optional
        Phase per axis, rad. Default 0 for every axis, except ``hysteresis3d``:
        (0.5, -0.5, 0), LR lagging and AP leading CC, which opens the 3D loop.
    offset_mm : (3,) float
        Middle of the excursion per axis, mm.
    shape_n : float, optional
        n of ``hysteresis3d`` (default 1); not allowed for the other shapes.
    """

    shape: str
    tau_s: float = DEFAULT_PERIOD_S
    amplitude_mm: tuple[float, float, float] = DEFAULT_AMPLITUDE_MM
    phase_rad: tuple[float, float, float] | None = None
    offset_mm: tuple[float, float, float] = DEFAULT_OFFSET_MM
    shape_n: float | None = None

    def __post_init__(self) -> None:
        def put(name: str, value: object) -> None:
            object.__setattr__(self, name, value)

        if self.shape not in WAVEFORM_SHAPES:
            raise MotionParameterError(
                f"unknown waveform {self.shape!r}; known: {', '.join(WAVEFORM_SHAPES)}",
                source="shape",
            )
        put("tau_s", _period(self.tau_s))
        put("amplitude_mm", _triple(self.amplitude_mm, "amplitude_mm", nonnegative=True))
        default_phase = HYSTERESIS_PHASE_RAD if self.shape == "hysteresis3d" else (0.0,) * 3
        phase = default_phase if self.phase_rad is None else self.phase_rad
        put("phase_rad", _triple(phase, "phase_rad"))
        put("offset_mm", _triple(self.offset_mm, "offset_mm"))
        if self.shape == "hysteresis3d":
            put("shape_n", _shape_n(1.0 if self.shape_n is None else self.shape_n))
        elif self.shape_n is not None:
            raise MotionParameterError(
                f"the shape n applies to seppenwoolde and hysteresis3d, not {self.shape}",
                source="shape_n",
            )

    @property
    def period_s(self) -> float:
        return self.tau_s

    @property
    def description(self) -> str:
        text = (f"{self.shape} tau={self.tau_s:g} s "
                f"{_amplitude_phase_text(self.amplitude_mm, self.phase_rad)}")
        if self.shape_n is not None:
            text += f" n={self.shape_n:g}"
        text += _offset_text(self.offset_mm)
        return text

    def flag_at(self, t_s: ArrayLike) -> np.ndarray:
        """Flag (4, N, 3) in mm, mm/s, mm/s^2, mm/s^3; see the class docstring."""
        t = as_times(t_s)
        u = t[:, None] / self.tau_s - np.asarray(self.phase_rad)[None, :] / math.pi
        w = unit_waveform(self.shape, u.ravel(), self.shape_n or 1.0).reshape(4, *u.shape)
        scale = np.asarray(self.amplitude_mm) / self.tau_s ** np.arange(4)[:, None, None]
        flag = w * scale
        flag[0] += np.asarray(self.offset_mm)
        return flag


def make_model(
    name: str,
    *,
    tau_s: float | None = None,
    shape_n: float | None = None,
    amplitude_mm: Sequence[float] | None = None,
    phase_rad: Sequence[float] | None = None,
    offset_mm: Sequence[float] | None = None,
    seed: int | None = None,
) -> Motion:
    """Build a model by name; ``None`` means the model's default.

    For ``seppenwoolde``, a ``seed`` switches on the realistic irregularity of
    :data:`IRREGULAR_DEFAULTS` (10 % amplitude and 5 % period cycle-to-cycle
    variation, 1 mm/min baseline drift, a 1 mm cardiac component at 1.2 Hz in CC and
    0.5 mm in LR and AP) drawn from that seed; without a seed the model is exactly
    periodic. The waveforms are deterministic and take no seed.

    Parameters
    ----------
    name : str
        One of :data:`MODEL_NAMES`.
    tau_s, shape_n, amplitude_mm, phase_rad, offset_mm, seed
        See :class:`SeppenwooldeModel` and :class:`Waveform`.

    Returns
    -------
    Motion

    Raises
    ------
    MotionParameterError
        Unknown name, a parameter that does not apply, or a value out of range (its
        ``source`` names the parameter).
    """
    given = {
        k: v
        for k, v in {
            "tau_s": tau_s,
            "shape_n": shape_n,
            "amplitude_mm": amplitude_mm,
            "phase_rad": phase_rad,
            "offset_mm": offset_mm,
        }.items()
        if v is not None
    }
    if name == "seppenwoolde":
        if seed is not None:
            given.update(IRREGULAR_DEFAULTS, seed=seed)
        return SeppenwooldeModel(**given)
    if name in WAVEFORM_SHAPES:
        if seed is not None:
            raise MotionParameterError(
                f"{name} is deterministic: a seed applies to seppenwoolde only", source="seed"
            )
        return Waveform(name, **given)
    raise MotionParameterError(
        f"unknown model {name!r}; known: {', '.join(MODEL_NAMES)}", source="name"
    )


#: Irregularity that :func:`make_model` switches on for a seeded ``seppenwoolde``.
IRREGULAR_DEFAULTS: dict[str, object] = {
    "amplitude_variation": 0.10,
    "period_variation": 0.05,
    "drift_mm_per_min": (1.0, 1.0, 1.0),
    "cardiac_mm": (0.5, 0.5, 1.0),
    "cardiac_hz": 1.2,
}
