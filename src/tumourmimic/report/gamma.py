"""Gamma-style pass rate of a tracked path: distance to agreement within a time window.

A reference sample ``(t_i, r_ref_i)`` passes when the true path comes within the distance
tolerance ``d`` of it within the time tolerance ``tau``:

.. math::

    \\mathrm{pass}_i \\iff \\min_{j:\\ |t_j - t_i| \\le \\tau} \\lVert r_j - r_{ref,i} \\rVert
    \\le d,

and the pass rate is the fraction of the evaluated reference samples that pass. It is the
time-domain analogue of the gamma test of dose distributions (a distance-to-agreement in
space becomes one in time), with a rectangular acceptance region: the classical gamma
index ``min_j sqrt((dt/tau)^2 + (dr/d)^2) <= 1`` accepts an ellipse inside this rectangle,
so it is never more lenient. A pure time lag of at most ``tau`` always passes; a constant
offset larger than ``d`` always fails.

The true path is taken at its samples (no interpolation between them): at 1 kHz and the
rig's speeds (below 100 mm/s) two samples are at most 0.1 mm apart, which the caller
should keep well below ``d``. Samples must be uniformly spaced in time.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

#: Reference samples evaluated per block (bounds the memory of the window view).
_BLOCK = 4096


def gamma_passes(t_s: np.ndarray, r_ref: np.ndarray, r_true: np.ndarray, *,
                 distance_tol: float, time_tol_s: float,
                 evaluate: np.ndarray | None = None) -> np.ndarray:
    """Which reference samples pass the gamma-style test.

    Parameters
    ----------
    t_s : (N,), s, uniformly spaced sample times shared by both paths
    r_ref, r_true : (N, D), reference and true path (any length unit, the same as
        ``distance_tol``; D = 3 for the end effector, 1 for one axis)
    distance_tol : distance tolerance d (> 0), in the unit of the paths
    time_tol_s : time tolerance tau (>= 0), s; a true sample counts when
        ``|t_j - t_i| <= tau`` (up to a rounding margin of 1e-6 of a sample)
    evaluate : (N,) bool, optional
        The reference samples to judge (all when None). The true path is searched over
        all N samples, so a window may reach across the edge of the evaluated stretch.

    Returns
    -------
    (M,) bool
        One entry per evaluated reference sample, in time order.
    """
    t = np.asarray(t_s, dtype=float)
    ref = np.asarray(r_ref, dtype=float)
    true = np.asarray(r_true, dtype=float)
    if ref.ndim == 1:
        ref = ref[:, None]
    if true.ndim == 1:
        true = true[:, None]
    n = t.shape[0]
    if ref.shape != true.shape or ref.shape[0] != n:
        raise ValueError(f"shapes differ: t {t.shape}, r_ref {ref.shape}, r_true {true.shape}")
    if not distance_tol > 0 or not time_tol_s >= 0:
        raise ValueError("need distance_tol > 0 and time_tol_s >= 0")
    idx = np.arange(n) if evaluate is None else np.flatnonzero(np.asarray(evaluate, bool))
    if idx.size == 0:
        return np.zeros(0, dtype=bool)
    if n > 1:
        dt = np.diff(t)
        step = float(np.median(dt))
        if not (step > 0 and np.allclose(dt, step, rtol=1e-6, atol=1e-9)):
            raise ValueError("the samples are not uniformly spaced in time")
        half = int(np.floor(time_tol_s / step + 1e-6))
    else:
        half = 0
    half = min(half, n)  # a window wider than the record reaches all of it
    # Pad the true path with +inf so the window of a sample near an edge only sees the
    # samples that exist; window w of the padded array is centred on sample w.
    pad = np.full((half, true.shape[1]), np.inf)
    padded = np.concatenate((pad, true, pad))
    windows = sliding_window_view(padded, 2 * half + 1, axis=0)  # (N, D, 2h+1)
    d2 = distance_tol * distance_tol
    out = np.empty(idx.size, dtype=bool)
    for b in range(0, idx.size, _BLOCK):
        sel = idx[b:b + _BLOCK]
        diff = windows[sel] - ref[sel][:, :, None]            # (B, D, 2h+1)
        with np.errstate(invalid="ignore"):                   # inf - x stays inf
            dist2 = np.einsum("bdw,bdw->bw", diff, diff)
        out[b:b + _BLOCK] = np.min(dist2, axis=1) <= d2
    return out


def gamma_pass_rate(t_s: np.ndarray, r_ref: np.ndarray, r_true: np.ndarray, *,
                    distance_tol: float, time_tol_s: float,
                    evaluate: np.ndarray | None = None) -> float:
    """Fraction (0..1) of the evaluated reference samples that pass :func:`gamma_passes`."""
    passes = gamma_passes(t_s, r_ref, r_true, distance_tol=distance_tol,
                          time_tol_s=time_tol_s, evaluate=evaluate)
    if passes.size == 0:
        raise ValueError("no reference samples to evaluate")
    return float(np.mean(passes))
