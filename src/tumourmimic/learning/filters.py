"""Zero-phase Q filter and smooth derivative flags of a learned correction.

The learned correction ``Delta`` (one cylinder axis, m) enters the flatness-based
feed-forward together with ``Delta'``, ``Delta''`` and ``Delta'''``, so it must be smooth
to the third derivative. Two trial kinds exist:

* **periodic** (one breathing period in continuous operation): the correction is a periodic
  sequence of ``N`` samples, ``Delta[N] = Delta[0]``. The Q filter works in the DFT domain
  with the squared Butterworth magnitude, which is exactly what a forward-backward pass
  gives on the infinite periodic extension, and the derivatives are spectral. Everything
  stays exactly periodic, so value and all derivatives join at the period boundary.
* **non-periodic** (one replay of a recorded trace): forward-backward Butterworth with
  even (or odd) reflection padding, then a least-squares B-spline of degree 5 whose
  derivatives give the flag, then an optional C^3 fade-in from zero at the start (and
  fade-out at the end), so a replay that starts from rest sees no step in ``x_d`` or its
  derivatives.

A *flag* is the stack ``flag[m] = d^m Delta / dt^m``, ``m = 0..3``, shape ``(4, N, ...)``
in m, m/s, m/s^2, m/s^3 (the flat-output flag, as in python-control's ``flatsys``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import interpolate, signal

from tumourmimic.errors import ControllerParameterError
from tumourmimic.flags import ORDERS, leibniz, step, window

#: Entries of a correction flag, Delta to Delta''' (:data:`tumourmimic.flags.ORDERS`).
N_FLAG = ORDERS


def butterworth_sos(cutoff_hz: float, dt: float, order: int = 4) -> NDArray[np.float64]:
    r"""Digital Butterworth low-pass in second-order sections (bilinear transform).

    Parameters
    ----------
    cutoff_hz : float, Hz
        -3 dB frequency of the single pass; ``0 < cutoff_hz < 0.5 / dt``.
    dt : float, s
        Sample time.
    order : int
        Filter order of the single pass (the forward-backward pass doubles it).

    Returns
    -------
    sos : ndarray, shape (n_sections, 6)
    """
    _check_q_parameters(cutoff_hz, dt, order)
    return signal.butter(order, cutoff_hz, btype="low", output="sos", fs=1.0 / dt)


def _check_q_parameters(cutoff_hz: float, dt: float, order: int) -> None:
    if not (math.isfinite(dt) and dt > 0.0):
        raise ControllerParameterError(f"sample time must be positive, got {dt!r} s",
                                       source="ilc.dt")
    nyquist = 0.5 / dt
    if not (math.isfinite(cutoff_hz) and 0.0 < cutoff_hz < nyquist):
        raise ControllerParameterError(
            f"Q-filter cutoff must lie in (0, {nyquist:g}) Hz at this rate, got {cutoff_hz!r}",
            source="ilc.q_cutoff_hz")
    if not (isinstance(order, int | np.integer) and 1 <= order <= 12):
        raise ControllerParameterError(f"Q-filter order must be an integer in 1..12, got {order!r}",
                                       source="ilc.q_order")


@dataclass(frozen=True)
class QFilter:
    r"""Zero-phase low-pass Q of the learning law.

    .. math::

        |Q(e^{j\omega \Delta t})| = |H(e^{j\omega \Delta t})|^2, \qquad \arg Q = 0,

    with ``H`` the digital Butterworth low-pass of order ``order`` and -3 dB frequency
    ``cutoff_hz``; the forward-backward pair therefore has -6 dB at ``cutoff_hz`` and an
    asymptotic slope of ``-40 * order`` dB/decade.

    Attributes
    ----------
    dt : float, s
        Sample time.
    cutoff_hz : float, Hz
        -3 dB frequency of a single pass.
    order : int
        Order of the single pass.
    periodic : bool
        True: circular filtering of one period (exactly periodic result). False: forward-
        backward filtering with reflection padding (scipy ``sosfiltfilt``).
    padtype : {"even", "odd"}
        Reflection used in non-periodic mode. "even" mirrors: as a matrix the filter then
        has a 2-norm of about 1, which the monotone convergence of the learning needs.
        "odd" (point reflection) keeps value and slope at the ends, but it extrapolates: a
        unit sample at the end becomes a step of height 2 in the padding, and the matrix
        norm grows to about 3 (a learning law with it converges, but not monotonically).
    """

    dt: float
    cutoff_hz: float
    order: int = 4
    periodic: bool = True
    padtype: Literal["odd", "even"] = "even"

    def __post_init__(self) -> None:
        _check_q_parameters(self.cutoff_hz, self.dt, self.order)
        if self.padtype not in ("odd", "even"):
            raise ControllerParameterError(
                f"Q-filter padding must be 'odd' or 'even', got {self.padtype!r}",
                source="ilc.q_padtype")

    @functools.cached_property
    def sos(self) -> NDArray[np.float64]:
        """Second-order sections of the single pass, shape (n_sections, 6)."""
        return butterworth_sos(self.cutoff_hz, self.dt, self.order)

    def gain(self, freqs_hz: ArrayLike) -> NDArray[np.float64]:
        """Real, non-negative gain ``|H|^2`` of the zero-phase filter at ``freqs_hz`` (Hz)."""
        f = np.abs(np.asarray(freqs_hz, dtype=float))
        # Every trial asks for the same frequency grid: keep the last answer (read-only).
        key = (f.shape, f.tobytes())
        cached = self.__dict__.get("_gain_cache")
        if cached is not None and cached[0] == key:
            return cached[1]
        _, h = signal.sosfreqz(self.sos, worN=f, fs=1.0 / self.dt)
        g = np.abs(h) ** 2
        g.setflags(write=False)
        self.__dict__["_gain_cache"] = (key, g)
        return g

    def padlen(self, n: int) -> int:
        """Reflection length in samples for non-periodic filtering of ``n`` samples.

        Three time constants of the cutoff (``3 / cutoff_hz``) let the filter's start-up
        transient die out inside the padding instead of inside the trial.
        """
        return int(min(n - 1, math.ceil(3.0 / (self.cutoff_hz * self.dt))))

    def __call__(self, x: ArrayLike) -> NDArray[np.float64]:
        """Filter along axis 0.

        Parameters
        ----------
        x : array-like, shape (N, ...)
            Samples of one trial (any trailing shape, e.g. one column per axis).

        Returns
        -------
        y : ndarray, shape (N, ...)
        """
        x = np.asarray(x, dtype=float)
        n = x.shape[0]
        if self.periodic:
            spectrum = np.fft.rfft(x, axis=0)
            g = self.gain(np.fft.rfftfreq(n, self.dt))
            return np.fft.irfft(spectrum * g.reshape((-1,) + (1,) * (x.ndim - 1)), n=n, axis=0)
        if n < 2:
            return x.copy()
        return signal.sosfiltfilt(self.sos, x, axis=0, padtype=self.padtype,
                                  padlen=self.padlen(n))


def periodic_flag(x: ArrayLike, dt: float, n_derivatives: int = 3) -> NDArray[np.float64]:
    r"""Spectral derivatives of one period of a periodic signal.

    .. math::

        x^{(m)}[n] = \mathcal{F}^{-1}\{(j\omega_k)^m X_k\}, \qquad
        \omega_k = 2\pi k / (N \Delta t),

    the exact derivatives of the trigonometric interpolant. For even ``N`` the Nyquist bin
    is dropped from odd derivatives (its derivative is not representable on the grid).
    Use it on a Q-filtered correction: the filter makes the interpolant smooth.

    Parameters
    ----------
    x : array-like, shape (N, ...)
        One period, ``x[N]`` would equal ``x[0]``.
    dt : float, s
        Sample time.
    n_derivatives : int
        Highest derivative order.

    Returns
    -------
    flag : ndarray, shape (n_derivatives + 1, N, ...)
        ``flag[m]`` in units of x per s^m.
    """
    x = np.asarray(x, dtype=float)
    n = x.shape[0]
    spectrum = np.fft.rfft(x, axis=0)
    jw = 2j * np.pi * np.fft.rfftfreq(n, dt)
    shape = (-1,) + (1,) * (x.ndim - 1)
    out = np.empty((n_derivatives + 1, *x.shape))
    out[0] = x
    for m in range(1, n_derivatives + 1):
        factor = jw**m
        if n % 2 == 0 and m % 2 == 1:
            factor[-1] = 0.0
        out[m] = np.fft.irfft(spectrum * factor.reshape(shape), n=n, axis=0)
    return out


def default_knot_spacing(cutoff_hz: float) -> float:
    """Knot spacing (s) of the smoothing spline for a Q cutoff: ``1 / (10 cutoff_hz)``.

    Ten knot intervals per period of the cutoff let a quintic spline follow what the Q
    filter passes: at the cutoff (gain 1/2) the third derivative of a sinusoid is met to
    about 0.3 % inside the trial, and at twice the cutoff the filter gain of order 4 is
    already 1/257. The spline cannot carry content above roughly five times the cutoff.
    """
    return 1.0 / (10.0 * cutoff_hz)


def spline_flag(x: ArrayLike, dt: float, knot_spacing_s: float, *, degree: int = 5,
                n_derivatives: int = 3) -> NDArray[np.float64]:
    r"""Least-squares B-spline fit of a non-periodic signal and its derivatives.

    .. math::

        s = \arg\min_{s \in S_{k,\tau}} \sum_n (x[n] - s(n \Delta t))^2,

    with :math:`S_{k,\tau}` the splines of degree ``k`` (``>= 5``: then ``s'''`` is still
    C^1) on uniform knots ``tau`` of spacing close to ``knot_spacing_s``. The fit is an
    orthogonal projection, so it never amplifies a signal (2-norm).

    Parameters
    ----------
    x : array-like, shape (N, ...)
        Samples at ``t = n dt``.
    dt : float, s
        Sample time.
    knot_spacing_s : float, s
        Target distance of the interior knots (see :func:`default_knot_spacing`).
    degree : int
        Spline degree, at least 5.
    n_derivatives : int
        Highest derivative order, at most ``degree - 2``.

    Returns
    -------
    flag : ndarray, shape (n_derivatives + 1, N, ...)
        ``flag[0]`` is the fitted spline, ``flag[m]`` its m-th derivative (units of x / s^m).
    """
    x = np.asarray(x, dtype=float)
    n = x.shape[0]
    if degree < 5:
        raise ControllerParameterError(f"spline degree must be at least 5, got {degree}",
                                       source="ilc.spline_degree")
    if n_derivatives > degree - 2:
        raise ControllerParameterError("spline derivative order must be at most degree - 2",
                                       source="ilc.spline_degree")
    t = np.arange(n) * dt
    duration = t[-1] if n > 1 else 0.0
    # At most one knot interval per degree+1 samples keeps the least-squares problem well
    # posed (Schoenberg-Whitney) for any N.
    n_intervals = int(max(1, min(round(duration / knot_spacing_s), (n - 1) // (degree + 1))))
    if n <= degree + 1 or duration <= 0.0:
        # Too short for a spline: a low-order polynomial of the same samples is the
        # smoothest honest answer.
        deg = max(0, min(n - 1, 3))
        coef = np.polynomial.polynomial.polyfit(t, x.reshape(n, -1), deg) if n > 1 else None
        out = np.zeros((n_derivatives + 1, *x.shape))
        if coef is None:
            out[0] = x
            return out
        for m in range(n_derivatives + 1):
            c = np.polynomial.polynomial.polyder(coef, m) if m else coef
            out[m] = np.polynomial.polynomial.polyval(t, c).T.reshape(x.shape)
        return out
    interior = np.linspace(0.0, duration, n_intervals + 1)[1:-1]
    knots = np.concatenate([np.zeros(degree + 1), interior, np.full(degree + 1, duration)])
    # Normal equations of a B-spline basis on uniform knots are banded and well
    # conditioned; they are an order of magnitude faster than QR for 60 000 samples.
    spl = interpolate.make_lsq_spline(t, x, knots, k=degree, axis=0, method="norm-eq")
    out = np.empty((n_derivatives + 1, *x.shape))
    out[0] = spl(t)
    for m in range(1, n_derivatives + 1):
        out[m] = spl.derivative(m)(t)
    return out


def _trailing(w: NDArray[np.float64], ndim: int) -> NDArray[np.float64]:
    """Reshape a window flag (M, N) to broadcast against a flag (M, N, ...) of ``ndim`` dims."""
    return w.reshape(w.shape + (1,) * (ndim - 2))


def fade_flag(flag: ArrayLike, dt: float, fade_in_s: float,
              fade_out_s: float = 0.0) -> NDArray[np.float64]:
    r"""Fade a non-periodic flag in from zero at the start (and out at the end) of a trial.

    .. math::

        \Delta_f(t) = w(t)\,\Delta(t),\qquad
        w(t) = p(t/T_{in})\,p((t_{end} - t)/T_{out}),

    (``p`` the smoothstep of :func:`tumourmimic.flags.window`, a factor 1 where a
    length is 0), so ``Delta_f`` and
    its first three derivatives are exactly zero at ``t = 0`` (and at ``t_end`` with a
    fade-out): a replay that starts from rest at ``x_ref(0)`` sees no step in ``x_d``.

    Parameters
    ----------
    flag : array-like, shape (4, N, ...)
    dt : float, s
    fade_in_s : float, s
        Fade-in length ``T_in``; 0 for none.
    fade_out_s : float, s
        Fade-out length ``T_out``; 0 for none. Each length is limited to half the trial.

    Returns
    -------
    faded : ndarray, shape (4, N, ...)
    """
    flag = np.asarray(flag, dtype=float)
    if fade_in_s <= 0.0 and fade_out_s <= 0.0:
        return flag.copy()
    n = flag.shape[1]
    t = np.arange(n) * dt
    t_end = t[-1]
    w = window(t, t_end, min(max(fade_in_s, 0.0), 0.5 * t_end),
               min(max(fade_out_s, 0.0), 0.5 * t_end))
    return leibniz(flag, _trailing(w, flag.ndim))


@functools.lru_cache(maxsize=8)
def _blend_window(n: int, dt: float, length: float, n_derivatives: int) -> NDArray[np.float64]:
    # The same window serves every period boundary of a run: computed once, read-only.
    w = step(np.arange(n) * dt, length, n_derivatives=n_derivatives)
    w.setflags(write=False)
    return w


def blend_flags(old: ArrayLike, new: ArrayLike, dt: float, blend_s: float) -> NDArray[np.float64]:
    r"""Join the correction of the last period to the new one without a step.

    .. math::

        \Delta_{applied}(t) = \Delta_{old}(t) + w(t)\,(\Delta_{new}(t) - \Delta_{old}(t)),
        \qquad w(t) = p(t / T_b),

    over one period ``t in [0, N dt)``. At ``t = 0`` the applied flag equals the old one,
    which (periodic) equals the flag at the end of the previous period, up to the third
    derivative; from ``t = T_b`` on it is the new correction.

    Parameters
    ----------
    old, new : array-like, shape (4, N, ...)
        Flags of the periodic corrections of the previous and of this period.
    dt : float, s
    blend_s : float, s
        Blend length ``T_b``, at most one period; 0 switches at the boundary.

    Returns
    -------
    applied : ndarray, shape (4, N, ...)
    """
    old = np.asarray(old, dtype=float)
    new = np.asarray(new, dtype=float)
    n = old.shape[1]
    if blend_s <= 0.0:
        return new.copy()
    w = _blend_window(n, float(dt), min(blend_s, n * dt), old.shape[0] - 1)
    return old + leibniz(new - old, _trailing(w, old.ndim))


def correction_flag(delta: ArrayLike, dt: float, *, periodic: bool,
                    knot_spacing_s: float) -> NDArray[np.float64]:
    """Flag (Delta, Delta', Delta'', Delta''') of a correction, spectral or spline.

    Parameters
    ----------
    delta : array-like, shape (N, ...), m
        A smooth (Q-filtered) correction.
    dt : float, s
    periodic : bool
        Spectral derivatives of one period (True) or a quintic least-squares spline (False;
        ``flag[0]`` is then the spline, not ``delta`` itself).
    knot_spacing_s : float, s
        Knot spacing of the spline (non-periodic only).

    Returns
    -------
    flag : ndarray, shape (4, N, ...)
    """
    if periodic:
        return periodic_flag(delta, dt, N_FLAG - 1)
    return spline_flag(delta, dt, knot_spacing_s, n_derivatives=N_FLAG - 1)
