"""Lifted (trial-domain) model of one closed-loop axis and its identification.

One axis of the closed loop, from the desired cylinder position ``x_d`` (what the learner
changes) to the measured position ``x_meas``, is taken as linear time-invariant over a
trial, with impulse response (Markov parameters) ``h[k]``, ``k = 0..M-1``:

.. math::

    x_{meas}[n] = \\sum_{k=0}^{M-1} h[k]\\, x_d[n-k] + d[n],

``d`` collecting what repeats (friction, load, model error) and what does not (noise).
Over a trial of ``N`` samples this is the lifted equation ``x_meas = G x_d + d`` with

* **non-periodic** trials (replay from rest): ``G`` lower-triangular Toeplitz,
  ``G[n, m] = h[n - m]`` for ``n >= m``;
* **periodic** trials (periodic steady state): ``G`` circulant with first column the
  impulse response wrapped onto one period, diagonalised by the DFT with eigenvalues
  ``G_k`` = the transfer function at ``omega_k = 2 pi k / (N dt)``.

With ``e = x_ref - x_meas`` and ``x_d = x_ref + Delta`` the change of the error from one
trial to the next is ``e^(j+1) - e^(j) = -G (Delta^(j+1) - Delta^(j))``: the repeating
part of ``d`` cancels, which is all the learning laws need.

Identification (:func:`identify_fir`) fits ``h`` by regularised least squares from a
trial's input/output pair, for instance ``u = x_ref + Delta`` (the applied ``x_d``) and
``y = x_meas`` from the closed loop, or from the *difference* of two trials (then the
repeating disturbance drops out and cannot bias the fit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import linalg, signal

from tumourmimic.errors import ControllerParameterError


def _as_vector(x: ArrayLike, name: str) -> NDArray[np.float64]:
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contains non-finite values")
    return x


@dataclass(frozen=True, eq=False)
class LiftedModel:
    """Impulse response of one closed-loop axis, ``x_d -> x_meas`` (dimensionless, m/m).

    Attributes
    ----------
    impulse_response : ndarray, shape (M,)
        Markov parameters ``h[0] = D``, ``h[k] = C A^(k-1) B``.
    dt : float, s
        Sample time the response belongs to.

    See also
    --------
    identify_fir : fit the impulse response from trial data.
    """

    impulse_response: NDArray[np.float64]
    dt: float

    def __post_init__(self) -> None:
        h = _as_vector(self.impulse_response, "impulse response").copy()
        h.setflags(write=False)
        object.__setattr__(self, "impulse_response", h)
        if not (math.isfinite(self.dt) and self.dt > 0.0):
            raise ControllerParameterError(f"sample time must be positive, got {self.dt!r} s",
                                           source="ilc.model.dt")

    @classmethod
    def from_impulse_response(cls, h: ArrayLike, dt: float) -> LiftedModel:
        """Model from Markov parameters ``h`` (shape (M,)) at sample time ``dt`` (s)."""
        return cls(np.asarray(h, dtype=float), dt)

    @classmethod
    def from_step_response(cls, s: ArrayLike, dt: float) -> LiftedModel:
        """Model from a unit-step response ``s[n]`` (shape (M,)): ``h[n] = s[n] - s[n-1]``."""
        s = _as_vector(s, "step response")
        return cls(np.diff(s, prepend=0.0), dt)

    @classmethod
    def from_state_space(cls, a: ArrayLike, b: ArrayLike, c: ArrayLike, d: ArrayLike,
                         dt: float, *, n_taps: int | None = None, rtol: float = 1e-10,
                         max_taps: int = 200_000) -> LiftedModel:
        """Model from a SISO discrete-time state-space ``x+ = A x + B u, y = C x + D u``.

        Parameters
        ----------
        a, b, c, d : array-like, shapes (n, n), (n, 1), (1, n), (1, 1)
        dt : float, s
        n_taps : int, optional
            Number of Markov parameters; by default until the response has decayed below
            ``rtol`` times its peak for a full ``5 n`` samples (the system must be stable).
        rtol : float
            Relative truncation level of the automatic length.
        max_taps : int
            Upper bound of the automatic length.
        """
        a = np.atleast_2d(np.asarray(a, dtype=float))
        b = np.asarray(b, dtype=float).reshape(-1)
        c = np.asarray(c, dtype=float).reshape(-1)
        d0 = float(np.asarray(d, dtype=float).reshape(-1)[0])
        n = a.shape[0]
        if a.shape != (n, n) or b.size != n or c.size != n:
            raise ValueError("state-space matrices have inconsistent shapes")
        if n_taps is None and n and np.max(np.abs(np.linalg.eigvals(a))) >= 1.0:
            raise ControllerParameterError(
                "the closed-loop model is not stable (eigenvalue on or outside the unit "
                "circle); give n_taps explicitly to lift it over a finite trial",
                source="ilc.model")
        limit = max_taps if n_taps is None else n_taps
        h = [d0]
        state = b.copy()
        peak = abs(d0)
        quiet = 0
        while len(h) < limit:
            hk = float(c @ state)
            h.append(hk)
            state = a @ state
            peak = max(peak, abs(hk))
            if n_taps is None:
                # a dead time at the start is not the decayed tail
                quiet = quiet + 1 if peak > 0.0 and abs(hk) <= rtol * peak else 0
                if quiet >= 5 * max(n, 1) and len(h) > 5 * max(n, 1):
                    break
        return cls(np.asarray(h[: len(h) - quiet] if n_taps is None else h), dt)

    @property
    def n_taps(self) -> int:
        """Length ``M`` of the impulse response."""
        return self.impulse_response.size

    @property
    def dc_gain(self) -> float:
        """Static gain ``sum_k h[k]``."""
        return float(np.sum(self.impulse_response))

    def truncated(self, n: int) -> NDArray[np.float64]:
        """Impulse response cut or zero-padded to ``n`` samples."""
        h = self.impulse_response[:n]
        return np.pad(h, (0, n - h.size))

    def matrix(self, n: int, *, periodic: bool = False) -> NDArray[np.float64]:
        """Dense lifted matrix ``G`` (n x n): lower-triangular Toeplitz or circulant."""
        if periodic:
            return linalg.circulant(self.wrapped(n))
        return linalg.toeplitz(self.truncated(n), np.zeros(n))

    def wrapped(self, n: int) -> NDArray[np.float64]:
        """First column of the circulant ``G``: ``c[m] = sum_p h[m + p n]``."""
        h = self.impulse_response
        pad = (-h.size) % n
        return np.pad(h, (0, pad)).reshape(-1, n).sum(axis=0)

    def circulant_spectrum(self, n: int) -> NDArray[np.complex128]:
        """Eigenvalues ``G_k`` of the circulant ``G`` at the rfft bins ``k = 0..n//2``."""
        return np.fft.rfft(self.wrapped(n))

    def frequency_response(self, freqs_hz: ArrayLike) -> NDArray[np.complex128]:
        """Transfer function ``sum_k h[k] exp(-j omega k dt)`` at ``freqs_hz`` (Hz)."""
        _, g = signal.freqz(self.impulse_response, worN=np.asarray(freqs_hz, dtype=float),
                            fs=1.0 / self.dt)
        return g

    def apply(self, u: ArrayLike, *, periodic: bool) -> NDArray[np.float64]:
        """``G u`` for a trial ``u`` (shape (N,)), by FFT convolution."""
        u = np.asarray(u, dtype=float)
        n = u.size
        if periodic:
            return np.fft.irfft(np.fft.rfft(u) * self.circulant_spectrum(n), n=n)
        return signal.oaconvolve(u, self.truncated(min(n, self.n_taps)))[:n]

    def apply_transpose(self, y: ArrayLike, *, periodic: bool) -> NDArray[np.float64]:
        """``G^T y`` for a trial ``y`` (shape (N,)): the adjoint, an anti-causal filter."""
        y = np.asarray(y, dtype=float)
        n = y.size
        if periodic:
            return np.fft.irfft(np.fft.rfft(y) * np.conj(self.circulant_spectrum(n)), n=n)
        return signal.oaconvolve(y[::-1], self.truncated(min(n, self.n_taps)))[:n][::-1]


@dataclass(frozen=True, eq=False)
class FirFit:
    """Result of :func:`identify_fir`.

    Attributes
    ----------
    model : LiftedModel
        The identified impulse response.
    fit_percent : float, %
        ``100 (1 - ||y - y_hat|| / ||y - mean y||)`` on the identification data.
    noise_std : float
        Standard deviation of the residual (units of y).
    decay : float
        Decay ``lambda`` per sample of the TC prior chosen by marginal likelihood.
    regularisation : float
        Ratio ``beta = sigma^2 / c`` of noise to prior variance chosen likewise.
    """

    model: LiftedModel
    fit_percent: float
    noise_std: float
    decay: float
    regularisation: float


def _regressor_gram(u: NDArray[np.float64], n_taps: int, periodic: bool,
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``U^T U`` (M x M) and the column means of the lagged regressor matrix ``U``.

    ``U[n, k] = u[n - k]`` with ``u[n < 0] = 0`` (non-periodic) or ``u[(n - k) mod N]``
    (periodic), built without forming the N x M matrix: O(M N) through lag products.
    """
    n = u.size
    if periodic:
        spec = np.fft.rfft(u)
        r = np.fft.irfft(np.abs(spec) ** 2, n=n)[:n_taps]
        return linalg.toeplitz(r), np.full(n_taps, u.mean())
    gram = np.empty((n_taps, n_taps))
    for d in range(n_taps):
        # (U^T U)[j-d, j] = sum_{m=0}^{N-1-j} u[m+d] u[m], a prefix sum of the lag-d products
        prefix = np.cumsum(u[d:] * u[: n - d])
        j = np.arange(d, n_taps)
        vals = prefix[n - 1 - j]
        gram[j - d, j] = vals
        gram[j, j - d] = vals
    csum = np.cumsum(u)
    means = csum[n - 1 - np.arange(n_taps)] / n
    return gram, means


def _regressor_cross(u: NDArray[np.float64], y: NDArray[np.float64], n_taps: int,
                     periodic: bool) -> NDArray[np.float64]:
    """``U^T y`` (M,): cross-correlation of y with u at lags 0..M-1."""
    n = u.size
    if periodic:
        return np.fft.irfft(np.conj(np.fft.rfft(u)) * np.fft.rfft(y), n=n)[:n_taps]
    length = 1 << math.ceil(math.log2(2 * n))
    corr = np.fft.irfft(np.conj(np.fft.rfft(u, length)) * np.fft.rfft(y, length), n=length)
    return corr[:n_taps]


def _tc_factor(n_taps: int, lam: float) -> NDArray[np.float64]:
    """Factor ``L`` with ``L L^T = P``, ``P[i, j] = lam^max(i, j)`` (the TC kernel).

    ``lam^max(i,j) = sum_{k >= max(i,j)} (lam^k - lam^(k+1)) + lam^(M-1)`` gives ``L``
    in closed form, upper triangular, without a numerical Cholesky of a nearly singular
    matrix.
    """
    k = np.arange(n_taps)
    col = lam**k - lam ** (k + 1)
    col[-1] = lam ** (n_taps - 1)
    return np.triu(np.ones((n_taps, n_taps))) * np.sqrt(col)[None, :]


def identify_fir(u: ArrayLike, y: ArrayLike, dt: float, *, n_taps: int | None = None,
                 memory_s: float = 0.25, periodic: bool = True) -> FirFit:
    r"""Identify the impulse response of ``u -> y`` by regularised FIR least squares.

    .. math::

        \hat h = \arg\min_h \|y - c - U h\|^2 + \beta\, h^T P_\lambda^{-1} h,
        \qquad P_\lambda[i, j] = \lambda^{\max(i, j)},

    with ``U[n, k] = u[n - k]`` (``u`` held at zero deviation before the trial for
    non-periodic data, wrapped for periodic data), an unpenalised offset ``c`` and the
    "tuned/correlated" prior ``P`` of Chen, Ohlsson and Ljung (2012) that asks for a smooth,
    exponentially decaying response. ``lambda`` and ``beta`` are chosen by maximising the
    marginal likelihood on a grid, so a trial that excites only a few harmonics (a breathing
    reference) still yields a sensible, smooth model instead of an ill-posed fit.

    Parameters
    ----------
    u : array-like, shape (N,)
        Input of the trial, e.g. the applied ``x_d = x_ref + Delta`` (m).
    y : array-like, shape (N,)
        Output, e.g. the measured cylinder position (m).
    dt : float, s
        Sample time.
    n_taps : int, optional
        FIR length ``M``; default ``round(memory_s / dt)``, at most ``N // 4``.
    memory_s : float, s
        Memory of the closed loop (time for its impulse response to die out).
    periodic : bool
        The data are one period of a periodic steady state (circular regression).

    Returns
    -------
    FirFit

    Notes
    -----
    In closed loop a repeating disturbance correlated with the reference (friction
    reversing with the velocity) biases any fit of ``(x_d, x_meas)``. Fitting the change
    between two trials, ``u = x_d^(j+1) - x_d^(j)`` and ``y = x_meas^(j+1) - x_meas^(j)``,
    removes it.
    """
    u = _as_vector(u, "input u")
    y = _as_vector(y, "output y")
    if u.size != y.size:
        raise ValueError(f"u and y differ in length ({u.size} vs {y.size})")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ControllerParameterError(f"sample time must be positive, got {dt!r} s",
                                       source="ilc.dt")
    n = u.size
    m = int(n_taps if n_taps is not None else max(2, round(memory_s / dt)))
    m = int(min(m, max(2, n // 4)))
    if periodic:
        u_dev = u - u.mean()
    else:
        u_dev = u - u[0]
    y_c = y - y.mean()
    if np.allclose(u_dev, 0.0):
        raise ControllerParameterError("the input does not change during the trial; nothing "
                                       "to identify a model from", source="ilc.identification")
    gram, means = _regressor_gram(u_dev, m, periodic)
    # Centering the regressor columns is the least-squares elimination of the offset c.
    gram_c = gram - n * np.outer(means, means)
    cross = _regressor_cross(u_dev, y_c, m, periodic)
    yty = float(y_c @ y_c)

    best: tuple[float, float, float, NDArray[np.float64]] | None = None
    for tail in (1e-1, 1e-2, 1e-3, 1e-4):
        lam = tail ** (1.0 / m)
        lt = _tc_factor(m, lam)
        phi_gram = lt.T @ gram_c @ lt
        phi_cross = lt.T @ cross
        s, v = linalg.eigh(phi_gram)
        s = np.clip(s, 0.0, None)
        z = v.T @ phi_cross
        scale = max(float(s.max()), 1e-300)
        for beta in scale * np.logspace(-9, 1, 41):
            quad = max(yty - float(np.sum(z**2 / (s + beta))), 1e-300)
            sigma2 = quad / n
            nll = n * math.log(sigma2) + float(np.sum(np.log1p(s / beta)))
            if best is None or nll < best[0]:
                eta = v @ (z / (s + beta))
                best = (nll, lam, beta, lt @ eta)
    assert best is not None
    _, lam, beta, h = best
    model = LiftedModel(h, dt)
    y_hat = model.apply(u_dev, periodic=periodic)
    resid = y_c - (y_hat - y_hat.mean())
    fit = 100.0 * (1.0 - float(np.linalg.norm(resid)) / max(float(np.linalg.norm(y_c)), 1e-300))
    return FirFit(model=model, fit_percent=fit, noise_std=float(np.std(resid)), decay=lam,
                  regularisation=beta)
