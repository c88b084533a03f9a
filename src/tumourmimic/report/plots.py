"""Figures of a closed-loop run, written as PNG (matplotlib, Agg backend).

- ``tracking.png``: reference and true end-effector position per axis (mm) over time.
- ``error.png``: end-effector error per axis and 3D norm (mm) over time, settling time marked.
- ``pneumatics.png``: measured chamber pressures (bar gauge) and valve inputs per cylinder.
- ``convergence.png``: RMS and maximum 3D error per trial, log scale (ILC learning curve).

Every figure is written atomically.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from tumourmimic.io.atomic import atomic_path

AXES = ("LR", "AP", "CC")
_COLORS = ("tab:blue", "tab:orange", "tab:green")


def _save(fig: plt.Figure, path: str | Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def plot_tracking(path: str | Path, t: np.ndarray, r_ref_m: np.ndarray, r_true_m: np.ndarray,
                  title: str) -> None:
    """Reference (dashed) and true (solid) end-effector position per axis, mm."""
    fig, axs = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for i, ax in enumerate(axs):
        ax.plot(t, r_ref_m[:, i] * 1e3, "--", color="0.3", lw=1.2, label="reference")
        ax.plot(t, r_true_m[:, i] * 1e3, color=_COLORS[i], lw=1.0, label="true (twin)")
        ax.set_ylabel(f"{AXES[i]} [mm]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axs[-1].set_xlabel("time [s]")
    axs[0].set_title(title)
    fig.tight_layout()
    _save(fig, path)


def plot_error(path: str | Path, t: np.ndarray, r_ref_m: np.ndarray, r_true_m: np.ndarray,
               unscored: np.ndarray, title: str) -> None:
    """End-effector error per axis and its 3D norm, mm; unscored stretches are shaded."""
    err = (r_true_m - r_ref_m) * 1e3
    fig, axs = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for i in range(3):
        axs[0].plot(t, err[:, i], color=_COLORS[i], lw=0.8, label=AXES[i])
    axs[0].set_ylabel("error per axis [mm]")
    axs[1].plot(t, np.linalg.norm(err, axis=1), color="k", lw=0.8, label="3D |e|")
    axs[1].set_ylabel("3D error [mm]")
    axs[1].set_xlabel("time [s]")
    for ax in axs:
        ax.fill_between(t, 0, 1, where=np.asarray(unscored, dtype=bool), color="0.88",
                        transform=ax.get_xaxis_transform(), label="not scored (ramps)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=4)
    axs[0].set_title(title)
    fig.tight_layout()
    _save(fig, path)


def plot_pneumatics(path: str | Path, t: np.ndarray, p_meas_pa: np.ndarray, u: np.ndarray,
                    ambient_pa: float, title: str) -> None:
    """Measured chamber pressures (bar gauge) and valve inputs, one column per cylinder."""
    fig, axs = plt.subplots(2, 3, figsize=(12, 6), sharex=True)
    for c in range(3):
        for ch, style in ((0, "-"), (1, "--")):
            k = 2 * c + ch
            name = f"{c + 1}{'AB'[ch]}"
            axs[0, c].plot(t, (p_meas_pa[:, k] - ambient_pa) * 1e-5, style, lw=0.8,
                           label=f"p_{name}")
            axs[1, c].plot(t, u[:, k], style, lw=0.8, label=f"u_{name}")
        axs[0, c].set_title(f"cylinder {c + 1}")
        axs[0, c].set_ylabel("pressure [bar gauge]")
        axs[1, c].set_ylabel("valve input [-1, 1]")
        axs[1, c].set_xlabel("time [s]")
        for ax in axs[:, c]:
            ax.grid(alpha=0.3)
            ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)


def plot_convergence(path: str | Path, rms_mm: Sequence[float], max_mm: Sequence[float],
                     title: str, baseline_rms_mm: float | None = None) -> None:
    """RMS and maximum 3D error per trial on a log scale."""
    trials = np.arange(1, len(rms_mm) + 1)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.semilogy(trials, rms_mm, "o-", label="3D RMS")
    ax.semilogy(trials, max_mm, "s-", label="3D max")
    if baseline_rms_mm is not None:
        ax.axhline(baseline_rms_mm, color="0.5", ls=":", label="RMS without ILC")
    ax.set_xlabel("trial")
    ax.set_ylabel("end-effector error [mm]")
    ax.set_xticks(trials)
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    _save(fig, path)
