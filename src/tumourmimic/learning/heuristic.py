"""Reference-update ILC with phase lead (``docs/MODEL.md`` eq. (14)), one axis.

.. math::

    x_d^{(j+1)} = x_{ref} + \\Delta^{(j+1)}, \\qquad
    \\Delta^{(j+1)} = Q\\left(\\Delta^{(j)} + \\gamma\\, q^{\\kappa} e^{(j)}\\right),
    \\qquad e^{(j)} = x_{ref} - x_{meas}^{(j)}.

Sign convention: ``e > 0`` means the axis stayed *below* the reference, so the correction
raises the desired position there. ``q^kappa`` is a lead of ``kappa`` samples,
``(q^kappa e)[n] = e[n + kappa]``, wrapped for periodic trials and holding the last sample
for non-periodic ones; it undoes the closed loop's lag so that the learning acts on the
error the correction actually causes. ``Q`` is the zero-phase low-pass of
:class:`~tumourmimic.learning.filters.QFilter`.

Convergence (periodic trials, circulant ``G``): the correction converges monotonically in
the 2-norm, and so does the error, iff

.. math::

    \\max_k\\, |Q_k|\\,|1 - \\gamma\\, e^{j \\omega_k \\kappa \\Delta t} G_k| < 1,

which :func:`heuristic_rate_spectrum` evaluates bin by bin. The limit is
``e_inf,k = (1 - Q_k) e_0,k / (1 - Q_k + gamma Q_k L_k G_k)``, ``L_k = exp(j w_k kappa dt)``:
zero where ``Q_k = 1``, the uncorrected error where ``Q_k = 0``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal

from tumourmimic.errors import ControllerParameterError
from tumourmimic.learning.filters import QFilter
from tumourmimic.learning.lifted import LiftedModel


def phase_lead(e: ArrayLike, kappa: int, *, periodic: bool) -> NDArray[np.float64]:
    """The lead operator ``q^kappa``: ``(q^kappa e)[n] = e[n + kappa]``.

    Parameters
    ----------
    e : array-like, shape (N, ...)
        Error of one trial along axis 0.
    kappa : int, samples
        Lead, ``>= 0``.
    periodic : bool
        Wrap around (True) or hold the last sample (False).

    Returns
    -------
    ndarray, shape (N, ...)
    """
    e = np.asarray(e, dtype=float)
    if kappa < 0:
        raise ControllerParameterError(f"phase lead must be >= 0 samples, got {kappa}",
                                       source="ilc.kappa")
    if kappa == 0:
        return e.copy()
    if periodic:
        return np.roll(e, -kappa, axis=0)
    n = e.shape[0]
    idx = np.minimum(np.arange(n) + kappa, n - 1)
    return e[idx]


def lead_matrix(n: int, kappa: int, *, periodic: bool) -> NDArray[np.float64]:
    """Dense ``N x N`` matrix of :func:`phase_lead` (for analysis and tests)."""
    return phase_lead(np.eye(n), kappa, periodic=periodic)


@dataclass(frozen=True)
class DelayEstimate:
    """Closed-loop delay from :func:`estimate_delay`.

    Attributes
    ----------
    samples : int
        The delay rounded to whole samples, clipped to ``[0, max]``: the lead ``kappa``.
    fractional_samples : float
        Sub-sample peak location (parabolic interpolation), unclipped.
    seconds : float, s
        ``fractional_samples * dt``.
    correlation : float
        Normalised cross-correlation at the peak (1 for a pure delay).
    """

    samples: int
    fractional_samples: float
    seconds: float
    correlation: float


def estimate_delay(u: ArrayLike, y: ArrayLike, dt: float, *, periodic: bool,
                   max_delay_s: float = 0.25) -> DelayEstimate:
    r"""Delay of the closed loop ``u -> y`` from one trial, by cross-correlation.

    .. math::

        \hat\tau = \arg\max_{\ell \in [-\ell_{max}, \ell_{max}]}
        \sum_n \tilde u[n]\, \tilde y[n + \ell],

    with ``u~, y~`` the signals minus their mean, circular for periodic trials; for
    non-periodic trials the Pearson correlation of ``u[n]`` and ``y[n + l]`` over their
    overlap (means and norms of the overlapping parts), so that a drift or the rest at the
    start of a replay does not pull the peak.
    For the closed loop ``u = x_d = x_ref + Delta`` (what was commanded in the trial) and
    ``y = x_meas``: the peak is the phase delay of the loop at the frequencies that carry
    the motion, i.e. the low-frequency group delay for a servo (``2 zeta / omega_n`` plus
    any dead time), which is what the lead must undo inside the Q band.

    Parameters
    ----------
    u, y : array-like, shape (N,)
        Command and response of one trial (m).
    dt : float, s
    periodic : bool
    max_delay_s : float, s
        Largest delay searched (and the clip of ``samples``).

    Returns
    -------
    DelayEstimate
    """
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    if u.shape != y.shape or u.ndim != 1:
        raise ValueError("u and y must be 1-D arrays of equal length")
    n = u.size
    max_lag = int(min(max(1, round(max_delay_s / dt)), n // 2 - 1))
    if max_lag < 1:
        raise ValueError("trial too short to estimate a delay")
    lags = np.arange(-max_lag, max_lag + 1)
    if periodic:
        uc = u - u.mean()
        yc = y - y.mean()
        corr = np.fft.irfft(np.conj(np.fft.rfft(uc)) * np.fft.rfft(yc), n=n)
        denom = float(np.linalg.norm(uc) * np.linalg.norm(yc))
        if denom <= 0.0:
            return DelayEstimate(0, 0.0, 0.0, 0.0)
        values = corr[lags % n] / denom
    else:
        values = _overlap_correlation(u, y, lags)
    i = int(np.argmax(values))
    frac = float(lags[i])
    if 0 < i < values.size - 1:
        ym, y0, yp = values[i - 1], values[i], values[i + 1]
        curvature = ym - 2.0 * y0 + yp
        if curvature < 0.0:
            frac += 0.5 * (ym - yp) / curvature
    samples = int(np.clip(round(frac), 0, max_lag))
    return DelayEstimate(samples=samples, fractional_samples=frac, seconds=frac * dt,
                         correlation=float(values[i]))


def _overlap_correlation(u: NDArray[np.float64], y: NDArray[np.float64],
                         lags: NDArray[np.int_]) -> NDArray[np.float64]:
    """Pearson correlation of ``u[n]`` with ``y[n + lag]`` over their overlap, per lag.

    Window sums come from prefix sums and the cross sums from one FFT correlation, so the
    cost is O(N log N) for any number of lags.
    """
    n = u.size
    scale_u = max(float(np.max(np.abs(u - u.mean()))), 1e-300)
    scale_y = max(float(np.max(np.abs(y - y.mean()))), 1e-300)
    u = (u - u.mean()) / scale_u
    y = (y - y.mean()) / scale_y
    cross = signal.correlate(y, u, mode="full", method="fft")[n - 1 + lags]
    cu, cu2 = np.concatenate([[0.0], np.cumsum(u)]), np.concatenate([[0.0], np.cumsum(u**2)])
    cy, cy2 = np.concatenate([[0.0], np.cumsum(y)]), np.concatenate([[0.0], np.cumsum(y**2)])
    # lag >= 0: u[0 : n-lag] with y[lag : n]; lag < 0: u[-lag : n] with y[0 : n+lag]
    u0 = np.where(lags >= 0, 0, -lags)
    u1 = np.where(lags >= 0, n - lags, n)
    y0 = np.where(lags >= 0, lags, 0)
    y1 = np.where(lags >= 0, n, n + lags)
    m = (u1 - u0).astype(float)
    su, su2 = cu[u1] - cu[u0], cu2[u1] - cu2[u0]
    sy, sy2 = cy[y1] - cy[y0], cy2[y1] - cy2[y0]
    cov = cross - su * sy / m
    var = np.clip(su2 - su**2 / m, 0.0, None) * np.clip(sy2 - sy**2 / m, 0.0, None)
    return np.where(var > 0.0, cov / np.sqrt(np.where(var > 0.0, var, 1.0)), 0.0)


@dataclass(frozen=True)
class HeuristicILC:
    """Parameters of the heuristic learning law for one axis (see the module docstring).

    Attributes
    ----------
    gamma : float
        Learning gain, dimensionless, ``0 < gamma`` (``< 2`` for convergence of a loop with
        unit gain; 0.3-0.7 is the usual range).
    kappa : int, samples
        Phase lead.
    periodic : bool
        Lead wraps (True) or holds the last sample (False).
    """

    gamma: float
    kappa: int
    periodic: bool

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gamma) and self.gamma > 0.0):
            raise ControllerParameterError(f"learning gain must be positive, got {self.gamma!r}",
                                           source="ilc.gamma")
        if self.kappa < 0:
            raise ControllerParameterError(f"phase lead must be >= 0 samples, got {self.kappa}",
                                           source="ilc.kappa")

    def increment(self, delta: ArrayLike, error: ArrayLike,
                  gain_scale: float = 1.0) -> NDArray[np.float64]:
        """Unfiltered increment ``s gamma q^kappa e`` (m) added to ``Delta`` before Q.

        Parameters
        ----------
        delta : array-like, shape (N,), m
            Correction applied in the trial (unused by this law; kept for a common API).
        error : array-like, shape (N,), m
            ``e = x_ref - x_meas`` of the trial.
        gain_scale : float
            Factor in (0, 1]: the guard's gain scale times the gain schedule's ``c_j``.
        """
        del delta
        return gain_scale * self.gamma * phase_lead(error, self.kappa, periodic=self.periodic)


def heuristic_update(delta: ArrayLike, error: ArrayLike, q: QFilter, law: HeuristicILC,
                     gain_scale: float = 1.0) -> NDArray[np.float64]:
    """One step ``Delta^(j+1) = Q(Delta^(j) + s gamma q^kappa e^(j))`` (shape (N,), m)."""
    delta = np.asarray(delta, dtype=float)
    return q(delta + law.increment(delta, error, gain_scale))


def heuristic_rate_spectrum(model: LiftedModel, n: int, q: QFilter, gamma: float,
                            kappa: int) -> NDArray[np.float64]:
    """Per-bin contraction ``|Q_k (1 - gamma L_k G_k)|`` of a periodic trial of ``n`` samples.

    Its maximum is the 2-norm of the (circulant) propagation operator ``Q (I - gamma L G)``;
    below 1 the learning converges monotonically.

    Returns
    -------
    rate : ndarray, shape (n // 2 + 1,)
    """
    freqs = np.fft.rfftfreq(n, model.dt)
    g = model.circulant_spectrum(n)
    lead = np.exp(2j * np.pi * freqs * kappa * model.dt)
    return q.gain(freqs) * np.abs(1.0 - gamma * lead * g)
