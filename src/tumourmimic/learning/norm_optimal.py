"""Norm-optimal ILC over the lifted model of one axis (``docs/MODEL.md`` eq. (15)).

The next correction minimises, for the lifted prediction
``e^(j+1) = e^(j) - G (Delta^(j+1) - Delta^(j))`` (see :mod:`tumourmimic.learning.lifted`),

.. math::

    J(\\Delta^{(j+1)}) = w_e \\|e^{(j+1)}\\|^2
        + w_d \\|\\Delta^{(j+1)} - \\Delta^{(j)}\\|^2 + w_s \\|\\Delta^{(j+1)}\\|^2 .

Setting the gradient to zero with ``delta = Delta^(j+1) - Delta^(j)``:

.. math::

    -w_e G^T (e^{(j)} - G\\delta) + w_d\\,\\delta + w_s (\\Delta^{(j)} + \\delta) = 0
    \\;\\Rightarrow\\;
    \\delta^* = (w_e G^T G + (w_d + w_s) I)^{-1} (w_e G^T e^{(j)} - w_s \\Delta^{(j)}),

and the update is ``Delta^(j+1) = Q(Delta^(j) + s delta*)`` with the guard's gain scale
``s`` and the zero-phase low-pass ``Q`` that keeps the learning inside the band where the
error repeats (and the correction smooth for the feed-forward).

Error propagation without Q and ``w_s = 0``: ``e^(j+1) = w_d (w_e G G^T + w_d I)^(-1) e^(j)``,
eigenvalues ``w_d / (w_e sigma_i^2 + w_d)`` in [0, 1): monotone convergence for any
model with full rank. With Q and ``w_s`` the correction converges to a limit instead
(periodic: per bin ``rate_k = Q_k |1 - s (w_e |G_k|^2 + w_s) / D_k|`` with
``D_k = w_e |G_k|^2 + w_d + w_s``, see :func:`norm_optimal_rate_spectrum`).

Tractability for long trials (60 s at 1 kHz, N = 60 000):

* periodic trials: ``G`` is circulant, so the normal equations diagonalise in the DFT:
  ``delta*_k = (w_e conj(G_k) E_k - w_s Delta_k) / D_k``, O(N log N), exact;
* non-periodic trials up to ``dense_max`` samples: Cholesky factor of the normal matrix,
  computed once and reused every trial;
* longer non-periodic trials: preconditioned conjugate gradients on the normal
  equations, the Toeplitz products ``G x`` and ``G^T y`` done by FFT convolution and a
  circulant preconditioner (the periodic solution on a zero-padded grid). The normal
  matrix is SPD; CG converges in a dozen or two products (about 1 s for N = 60 000)
  without decimating the grid, so the answer is the one of the full-rate problem and
  needs no interpolation back to the control rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import fft as sp_fft
from scipy import linalg
from scipy.sparse.linalg import LinearOperator, cg

from tumourmimic.errors import ControllerParameterError
from tumourmimic.learning.filters import QFilter
from tumourmimic.learning.lifted import LiftedModel


@dataclass(frozen=True)
class NormOptimalWeights:
    """Weights of the norm-optimal cost (dimensionless: error and correction are both m).

    Attributes
    ----------
    error : float
        ``w_e > 0`` on the predicted error of the next trial.
    change : float
        ``w_d > 0`` on the change of the correction; larger means slower, more cautious
        learning (per-bin rate ``w_d / (w_e |G_k|^2 + w_d)`` for an exact model). In the
        Kalman reading of the law (:mod:`~tumourmimic.learning.schedule`) ``w_d / w_e`` is
        the ratio of the non-repeating error variance to the prior variance of the
        repeating error: the default 1 (first in-band step 1/2, as the heuristic's
        ``gamma``) says that before any trial both are taken as equally large. The
        measured repeating share of the error is below that, so a smaller ``w_d`` (a
        near-inverse first step) only adds non-repeating error.
    correction : float
        ``w_s >= 0`` on the correction itself: a small value keeps the correction bounded
        where the model is poor, at the price of a residual error.
    """

    error: float = 1.0
    change: float = 1.0
    correction: float = 0.0

    def __post_init__(self) -> None:
        for name, value, low_ok in (("error", self.error, False),
                                    ("change", self.change, False),
                                    ("correction", self.correction, True)):
            if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not low_ok):
                raise ControllerParameterError(
                    f"norm-optimal weight '{name}' must be {'>= 0' if low_ok else '> 0'}, "
                    f"got {value!r}", source=f"ilc.weights.{name}")


class NormOptimalILC:
    """Norm-optimal increment for one axis, precomputed for a fixed trial length.

    Parameters
    ----------
    model : LiftedModel
        Lifted model of the closed-loop axis ``x_d -> x_meas``.
    n_samples : int
        Trial length ``N``.
    weights : NormOptimalWeights
    periodic : bool
        Circulant model and DFT solution (True) or lower-triangular Toeplitz (False).
    dense_max : int
        Longest non-periodic trial solved by a dense Cholesky factor; longer ones use CG.
    cg_rtol : float
        Relative residual at which CG stops (the Q filter after the update makes a
        tighter solve pointless).
    """

    def __init__(self, model: LiftedModel, n_samples: int, weights: NormOptimalWeights, *,
                 periodic: bool, dense_max: int = 2000, cg_rtol: float = 1e-7) -> None:
        if n_samples < 2:
            raise ValueError(f"a trial needs at least 2 samples, got {n_samples}")
        self.model = model
        self.n_samples = int(n_samples)
        self.weights = weights
        self.periodic = periodic
        self.cg_rtol = cg_rtol
        w = weights
        self._shift = w.change + w.correction
        self._spectrum: NDArray[np.complex128] | None = None
        self._cho: tuple[NDArray[np.float64], bool] | None = None
        self._g: NDArray[np.float64] | None = None
        self._x0: NDArray[np.float64] | None = None
        self._precond: LinearOperator | None = None
        if periodic:
            self._spectrum = model.circulant_spectrum(self.n_samples)
        elif self.n_samples <= dense_max:
            g = model.matrix(self.n_samples)
            self._g = g
            self._cho = linalg.cho_factor(w.error * (g.T @ g) + self._shift * np.eye(g.shape[0]))
        self.last_cg_iterations = 0

    def _preconditioner(self) -> LinearOperator:
        """Circulant preconditioner ``R C^-1 R^T`` of the normal matrix.

        ``C`` is the circulant of length ``L >= N + M`` that embeds the Toeplitz
        ``w_e G^T G + (w_d + w_s) I`` (eigenvalues ``w_e |G_k|^2 + w_d + w_s``); ``R``
        keeps the first ``N`` samples. It is SPD, costs two FFTs, and makes the CG
        iteration count independent of how badly the model is conditioned.
        """
        n = self.n_samples
        if self._precond is None:
            length = sp_fft.next_fast_len(n + self.model.n_taps, real=True)
            g = np.fft.rfft(self.model.truncated(min(self.model.n_taps, length)), length)
            inv = 1.0 / (self.weights.error * np.abs(g) ** 2 + self._shift)

            def apply(x: NDArray[np.float64]) -> NDArray[np.float64]:
                return np.fft.irfft(np.fft.rfft(np.ravel(x), length) * inv, length)[:n]

            self._precond = LinearOperator((n, n), matvec=apply, dtype=float)
        return self._precond

    def increment(self, delta: ArrayLike, error: ArrayLike,
                  gain_scale: float = 1.0) -> NDArray[np.float64]:
        """``s delta*`` (shape (N,), m): the scaled minimiser of the cost for the next trial.

        Parameters
        ----------
        delta : array-like, shape (N,), m
            Correction applied in the trial.
        error : array-like, shape (N,), m
            ``e = x_ref - x_meas`` of the trial.
        gain_scale : float
            Factor in (0, 1]: the guard's gain scale times the gain schedule's ``c_j``.
        """
        delta = np.asarray(delta, dtype=float)
        error = np.asarray(error, dtype=float)
        n = self.n_samples
        if delta.shape != (n,) or error.shape != (n,):
            raise ValueError(f"delta and error must have shape ({n},)")
        w = self.weights
        if self._spectrum is not None:
            g = self._spectrum
            num = w.error * np.conj(g) * np.fft.rfft(error) - w.correction * np.fft.rfft(delta)
            step = np.fft.irfft(num / (w.error * np.abs(g) ** 2 + self._shift), n=n)
            return gain_scale * step
        if self._cho is not None and self._g is not None:
            rhs = w.error * (self._g.T @ error) - w.correction * delta
            return gain_scale * linalg.cho_solve(self._cho, rhs)
        rhs = w.error * self.model.apply_transpose(error, periodic=False) - w.correction * delta
        model = self.model

        def normal(x: NDArray[np.float64]) -> NDArray[np.float64]:
            x = np.ravel(x)
            return w.error * model.apply_transpose(model.apply(x, periodic=False),
                                                   periodic=False) + self._shift * x

        count = [0]

        def callback(_: NDArray[np.float64]) -> None:
            count[0] += 1

        op = LinearOperator((n, n), matvec=normal, dtype=float)
        sol, info = cg(op, rhs, x0=self._x0, rtol=self.cg_rtol, atol=0.0, maxiter=10 * n,
                       callback=callback, M=self._preconditioner())
        if info != 0:
            raise RuntimeError(f"conjugate gradients did not converge (info={info})")
        self.last_cg_iterations = count[0]
        # The optimal step changes slowly from trial to trial: warm start the next solve.
        self._x0 = sol
        return gain_scale * sol


def norm_optimal_rate_spectrum(model: LiftedModel, n: int, q: QFilter,
                               weights: NormOptimalWeights, gain_scale: float = 1.0,
                               true_model: LiftedModel | None = None) -> NDArray[np.float64]:
    r"""Per-bin contraction of the periodic norm-optimal update.

    .. math::

        \rho_k = |Q_k|\,\left|1 - s\,
                 \frac{w_e \bar G_k G^{true}_k + w_s}{w_e |G_k|^2 + w_d + w_s}\right|,

    ``G`` the model used by the learner and ``G^true`` the plant (the model itself when
    ``true_model`` is None). Its maximum is the 2-norm of the circulant propagation operator;
    below 1 the correction and the error converge monotonically.

    Returns
    -------
    rate : ndarray, shape (n // 2 + 1,)
    """
    freqs = np.fft.rfftfreq(n, model.dt)
    g = model.circulant_spectrum(n)
    gt = g if true_model is None else true_model.circulant_spectrum(n)
    w = weights
    d = w.error * np.abs(g) ** 2 + w.change + w.correction
    return q.gain(freqs) * np.abs(1.0 - gain_scale * (w.error * np.conj(g) * gt + w.correction) / d)
