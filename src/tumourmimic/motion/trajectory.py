"""The trajectory currency of the package: end-effector flags in millimetres.

A *flag* stacks a position and its first three time derivatives::

    flag_mm[0]  position      mm
    flag_mm[1]  velocity      mm/s
    flag_mm[2]  acceleration  mm/s^2
    flag_mm[3]  jerk          mm/s^3

each of shape ``(N, 3)`` with the columns in the order of :data:`AXES` (LR, AP, CC).
Everything that describes motion (breathing models, waveforms, imported traces, ramps)
is a :class:`Motion`, which evaluates its flag at arbitrary instants
(:meth:`Motion.flag_at`) and samples it on a uniform grid (:meth:`Motion.sample`), giving
:class:`MotionSamples`. The experiment converts to metres (:attr:`MotionSamples.flag_m`)
and maps the flag through the inverse kinematics.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import overload

import numpy as np
from numpy.typing import ArrayLike

from tumourmimic.errors import MotionParameterError

#: End-effector axes, in the column order of every flag: left-right, anterior-posterior,
#: cranio-caudal (superior-inferior).
AXES: tuple[str, str, str] = ("LR", "AP", "CC")
#: Column index of each axis name.
AXIS_INDEX: dict[str, int] = {name: i for i, name in enumerate(AXES)}
#: Meaning and unit of each entry of the flag's first dimension.
DERIVATIVES: tuple[str, ...] = ("position", "velocity", "acceleration", "jerk")
DERIVATIVE_UNITS: tuple[str, ...] = ("mm", "mm/s", "mm/s^2", "mm/s^3")
#: Largest number of samples :meth:`Motion.sample` will allocate (about 1 GB of flag).
MAX_SAMPLES = 10_000_000


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


class _FlagRow:
    """Read-only attribute of :class:`MotionSamples`: the flag's derivative ``order``.

    Named and documented from :data:`DERIVATIVES` and :data:`DERIVATIVE_UNITS`.
    """

    def __init__(self, order: int):
        self.order = order
        self.__doc__ = (f"{DERIVATIVES[order].capitalize()}, shape (N, 3), "
                        f"{DERIVATIVE_UNITS[order]}.")

    @overload
    def __get__(self, samples: None, owner: type) -> _FlagRow: ...
    @overload
    def __get__(self, samples: MotionSamples, owner: type | None = None) -> np.ndarray: ...

    def __get__(self, samples: MotionSamples | None, owner: type | None = None
                ) -> np.ndarray | _FlagRow:
        return self if samples is None else samples.flag_mm[self.order]


@dataclass(frozen=True, eq=False)
class MotionSamples:
    """A motion sampled on a uniform time grid, with derivatives up to jerk.

    Parameters
    ----------
    t_s : ndarray, shape (N,)
        Sample instants, s, strictly increasing, spacing ``1 / rate_hz``.
    flag_mm : ndarray, shape (4, N, 3)
        ``flag_mm[j, i, k]``: j-th time derivative of the end-effector position on axis
        ``AXES[k]`` at ``t_s[i]``; units mm, mm/s, mm/s^2, mm/s^3 for j = 0..3.
    rate_hz : float
        Sample rate, Hz.
    source : str
        Human-readable description of where the motion came from.

    Notes
    -----
    The arrays are copied and made read-only, so a ``MotionSamples`` can be shared
    between the controller, the learning and the evaluation without defensive copies.
    """

    t_s: np.ndarray
    flag_mm: np.ndarray
    rate_hz: float
    source: str

    def __post_init__(self) -> None:
        t = _readonly(self.t_s)
        flag = _readonly(self.flag_mm)
        if t.ndim != 1 or t.size < 1:
            raise ValueError(f"t_s must be 1-D and non-empty, got shape {t.shape}")
        if flag.shape != (4, t.size, 3):
            raise ValueError(f"flag_mm must have shape (4, {t.size}, 3), got {flag.shape}")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "flag_mm", flag)
        object.__setattr__(self, "rate_hz", float(self.rate_hz))

    @property
    def t(self) -> np.ndarray:
        """Alias of :attr:`t_s` (s)."""
        return self.t_s

    @property
    def n_samples(self) -> int:
        """Number of samples N."""
        return int(self.t_s.size)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample, s."""
        return float(self.t_s[-1] - self.t_s[0])

    position_mm = _FlagRow(0)
    velocity_mm_s = _FlagRow(1)
    acceleration_mm_s2 = _FlagRow(2)
    jerk_mm_s3 = _FlagRow(3)

    @property
    def flag_m(self) -> np.ndarray:
        """The flag in SI units (m, m/s, m/s^2, m/s^3), shape (4, N, 3), a new array."""
        return self.flag_mm * 1e-3

    def peak_to_peak_mm(self) -> np.ndarray:
        """Peak-to-peak position per axis, shape (3,), mm."""
        return np.ptp(self.position_mm, axis=0)

    def peak_abs(self, order: int) -> np.ndarray:
        """Largest absolute value of derivative ``order`` (0..3) per axis, shape (3,)."""
        return np.max(np.abs(self.flag_mm[order]), axis=0)


class Motion(abc.ABC):
    """Anything that yields an end-effector flag at arbitrary instants.

    Subclasses implement :meth:`flag_at`, :attr:`duration_s` and :attr:`description`, and
    :attr:`period_s` when they repeat; :meth:`sample` is shared.
    """

    @abc.abstractmethod
    def flag_at(self, t_s: ArrayLike) -> np.ndarray:
        """Flag at the instants ``t_s``.

        Parameters
        ----------
        t_s : array-like, shape (N,)
            Instants, s, in the motion's own time (0 is its start).

        Returns
        -------
        ndarray, shape (4, N, 3)
            Position (mm) and its first three derivatives (mm/s, mm/s^2, mm/s^3) per
            axis (LR, AP, CC).
        """

    @property
    def period_s(self) -> float | None:
        """Period, s, if the motion repeats exactly; ``None`` otherwise.

        ``None`` here: a motion repeats only where it says so (the periodic models, a
        window of one).
        """
        return None

    @property
    @abc.abstractmethod
    def duration_s(self) -> float | None:
        """Length, s, of a finite motion (trace, segment, ramped run); ``None`` if endless."""

    @property
    @abc.abstractmethod
    def description(self) -> str:
        """One-line human-readable description."""

    def sample(
        self,
        rate_hz: float,
        duration_s: float | None = None,
        *,
        start_s: float = 0.0,
        endpoint: bool = True,
    ) -> MotionSamples:
        r"""Sample the flag on a uniform grid.

        .. math:: t_i = t_\mathrm{start} + i / f_s, \quad i = 0 \dots N-1,

        with :math:`N = \lfloor D f_s \rfloor + 1` when ``endpoint`` (the last sample at
        or just before :math:`t_\mathrm{start} + D`) and :math:`N = \lceil D f_s \rceil`
        otherwise (for one period of a periodic trial, which the next trial continues).

        Parameters
        ----------
        rate_hz : float
            Sample rate :math:`f_s`, Hz.
        duration_s : float, optional
            Length :math:`D`, s. Defaults to what is left of a finite motion after
            ``start_s``; required for endless models.
        start_s : float
            First instant, s, in the motion's own time.
        endpoint : bool
            Whether the grid includes :math:`t_\mathrm{start} + D` itself.

        Returns
        -------
        MotionSamples
        """
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise MotionParameterError(
                f"the sample rate must be a positive number of Hz, got {rate_hz}",
                source="rate_hz",
            )
        if not math.isfinite(start_s):
            raise MotionParameterError(f"start must be finite, got {start_s}", source="start_s")
        if duration_s is None:
            if self.duration_s is None:
                raise MotionParameterError(
                    "this motion is endless: give a duration in s", source="duration_s"
                )
            duration_s = self.duration_s - start_s
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise MotionParameterError(
                f"the duration must be a positive number of s, got {duration_s:g}",
                source="duration_s",
            )
        # The 1e-9 keeps D * f_s = 600.0000000001 from losing its last sample to rounding.
        span = duration_s * rate_hz
        n = math.floor(span + 1e-9) + 1 if endpoint else max(1, math.ceil(span - 1e-9))
        if n > MAX_SAMPLES:
            raise MotionParameterError(
                f"{n} samples requested ({duration_s:g} s at {rate_hz:g} Hz); "
                f"at most {MAX_SAMPLES} are allowed",
                source="rate_hz",
            )
        t = start_s + np.arange(n) / rate_hz
        return MotionSamples(t, self.flag_at(t), rate_hz, self.description)


def as_times(t_s: ArrayLike) -> np.ndarray:
    """Validate instants: a finite 1-D float array (a scalar becomes shape (1,))."""
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    if t.ndim != 1:
        raise MotionParameterError(f"times must be 1-D, got shape {t.shape}", source="t_s")
    if not np.all(np.isfinite(t)):
        raise MotionParameterError("times must be finite", source="t_s")
    return t


class Segment(Motion):
    r"""A window of another motion, re-timed to start at 0.

    .. math:: r_\mathrm{seg}(t) = r(t + t_\mathrm{start}), \quad 0 \le t \le D

    Parameters
    ----------
    motion : Motion
        The source motion.
    start_s : float
        Where the window starts in the source's time, s.
    duration_s : float, optional
        Window length, s; default: the rest of a finite source.

    Raises
    ------
    MotionParameterError
        If the window does not lie inside a finite source.
    """

    def __init__(self, motion: Motion, start_s: float = 0.0, duration_s: float | None = None):
        if not (math.isfinite(start_s) and start_s >= 0):
            raise MotionParameterError(
                f"the start must be a number of s >= 0, got {start_s:g}", source="start_s"
            )
        total = motion.duration_s
        if total is not None and start_s >= total:
            raise MotionParameterError(
                f"the start {start_s:g} s lies at or after the end of the motion ({total:g} s)",
                source="start_s",
            )
        if duration_s is None:
            if total is None:
                raise MotionParameterError(
                    "an endless motion needs a segment duration", source="duration_s"
                )
            duration_s = total - start_s
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise MotionParameterError(
                f"the duration must be a positive number of s, got {duration_s:g}",
                source="duration_s",
            )
        # Tolerate rounding in start + duration against the end of a trace.
        if total is not None and start_s + duration_s > total * (1 + 1e-12) + 1e-9:
            raise MotionParameterError(
                f"the segment {start_s:g} s + {duration_s:g} s runs past the end of the "
                f"motion ({total:g} s); at most {total - start_s:g} s are left",
                source="duration_s",
            )
        self.motion = motion
        self.start_s = float(start_s)
        self._duration_s = float(duration_s)

    def flag_at(self, t_s: ArrayLike) -> np.ndarray:
        return self.motion.flag_at(as_times(t_s) + self.start_s)

    @property
    def period_s(self) -> float | None:
        return self.motion.period_s

    @property
    def duration_s(self) -> float | None:
        return self._duration_s

    @property
    def description(self) -> str:
        end = self.start_s + self._duration_s
        return f"{self.motion.description} [{self.start_s:g} s to {end:g} s]"
