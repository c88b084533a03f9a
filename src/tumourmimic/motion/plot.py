"""Overview figure of a sampled motion: positions over time and the 3D loop."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from tumourmimic.io.atomic import atomic_path
from tumourmimic.motion.feasibility import FeasibilityReport
from tumourmimic.motion.trajectory import AXES, MotionSamples

_COLOURS = {"LR": "tab:blue", "AP": "tab:orange", "CC": "tab:green"}
#: Formats :func:`save_motion_plot` writes, by extension.
PLOT_FORMATS = (".png", ".pdf", ".svg")


def motion_figure(
    samples: MotionSamples, report: FeasibilityReport | None = None, title: str | None = None
) -> Figure:
    """Figure with position and velocity per axis over time and the trajectory loops.

    Top: position (mm) per axis over time, with the workspace limits dashed (those near
    the motion's range) when a feasibility report is given, and workspace violations in
    red. Bottom: velocity (mm/s) over time, with speed and acceleration violations in
    red. Right: the 3D path and its AP-CC and LR-CC projections (the hysteresis
    loops), coloured by time.

    Parameters
    ----------
    samples : MotionSamples
    report : FeasibilityReport, optional
    title : str, optional
        Default: ``samples.source``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = plt.figure(figsize=(15, 8.5), layout="constrained")
    grid = fig.add_gridspec(2, 3, width_ratios=[2.2, 1, 1])
    ax_pos = fig.add_subplot(grid[0, 0])
    ax_vel = fig.add_subplot(grid[1, 0], sharex=ax_pos)
    ax_3d = fig.add_subplot(grid[0, 1:], projection="3d")
    ax_ap = fig.add_subplot(grid[1, 1])
    ax_lr = fig.add_subplot(grid[1, 2], sharey=ax_ap)

    t = samples.t_s
    pos = samples.position_mm
    for k, axis in enumerate(AXES):
        ax_pos.plot(t, pos[:, k], color=_COLOURS[axis], lw=1.2, label=axis)
        ax_vel.plot(t, samples.velocity_mm_s[:, k], color=_COLOURS[axis], lw=1.0, label=axis)
    # Keep the motion readable: the workspace lines are drawn only where they fall in or
    # near the range of the motion, not forced into view. Headroom above keeps the legend
    # off the curves.
    span = max(float(np.ptp(pos)), 1.0)
    y_lo, y_hi = pos.min() - 0.12 * span, pos.max() + 0.3 * span
    ax_pos.set_ylim(y_lo, y_hi)
    limits_shown = False
    marked = {ax_pos: False, ax_vel: False}
    if report is not None:
        lim = report.limits
        shared: dict[float, list[str]] = {}
        for k, axis in enumerate(AXES):
            for bound in (lim.workspace_min_mm[k], lim.workspace_max_mm[k]):
                shared.setdefault(bound, []).append(axis)
        for bound, names in shared.items():
            if y_lo <= bound <= y_hi:
                ax_pos.axhline(bound, color="0.35", ls="--", lw=1.0)
                ax_pos.annotate(
                    f"{', '.join(names)} workspace {'max' if bound > 0 else 'min'}",
                    (0.005, bound),
                    xycoords=("axes fraction", "data"),
                    xytext=(0, 2),
                    textcoords="offset points",
                    fontsize=8,
                    color="0.35",
                )
                limits_shown = True
        for v in report.violations:
            ax = ax_pos if v.kind == "workspace" else ax_vel
            ax.axvspan(v.t_start_s, v.t_end_s, color="red", alpha=0.2, lw=0)
            # A line as well: a violation of a few samples is narrower than a pixel.
            ax.axvline(
                0.5 * (v.t_start_s + v.t_end_s),
                color="red",
                lw=0.8,
                alpha=0.6,
                label=None if marked[ax] else "limit violation",
            )
            marked[ax] = True
    ax_pos.set_ylabel("position [mm]")
    ax_pos.set_title("Position per axis" + (" (dashed: workspace limits)" if limits_shown else ""))
    ax_vel.set_ylim(*_headroom(samples.velocity_mm_s))
    ax_pos.legend(loc="upper right", ncols=4)
    ax_pos.grid(alpha=0.3)
    ax_pos.tick_params(labelbottom=False)
    ax_vel.set_xlabel("time [s]")
    ax_vel.set_ylabel("velocity [mm/s]")
    ax_vel.set_title("Velocity per axis (red: speed or acceleration limit exceeded)")
    ax_vel.legend(loc="upper right", ncols=4)
    ax_vel.grid(alpha=0.3)

    lr, ap, cc = pos[:, 0], pos[:, 1], pos[:, 2]
    ax_3d.plot(lr, ap, cc, color="0.6", lw=0.8, label="path")
    ax_3d.scatter(
        lr[:: _stride(t)],
        ap[:: _stride(t)],
        cc[:: _stride(t)],
        c=t[:: _stride(t)],
        cmap="viridis",
        s=6,
    )
    ax_3d.scatter([lr[0]], [ap[0]], [cc[0]], color="black", marker="o", s=30, label="start")
    ax_3d.set_xlabel("LR [mm]")
    ax_3d.set_ylabel("AP [mm]")
    ax_3d.set_zlabel("CC [mm]")
    ax_3d.set_title("3D trajectory")
    ax_3d.legend(loc="upper left")

    for ax, x, name in ((ax_ap, ap, "AP"), (ax_lr, lr, "LR")):
        points = ax.scatter(x, cc, c=t, cmap="viridis", s=2, lw=0)
        ax.plot(x, cc, color="0.5", lw=0.5, alpha=0.6)
        ax.set_xlabel(f"{name} [mm]")
        ax.set_title(f"Loop CC vs {name}")
        ax.grid(alpha=0.3)
    ax_ap.set_ylabel("CC [mm]")
    ax_lr.tick_params(labelleft=False)
    fig.colorbar(points, ax=[ax_ap, ax_lr], label="time [s]", shrink=0.9)
    fig.suptitle(title or samples.source, fontsize=11)
    return fig


def _headroom(values: np.ndarray) -> tuple[float, float]:
    span = max(float(np.ptp(values)), 1.0)
    return float(values.min()) - 0.08 * span, float(values.max()) + 0.25 * span


def _stride(t: np.ndarray) -> int:
    # About 2000 markers are plenty for the colour cue and keep the 3D plot fast.
    return max(1, t.size // 2000)


def save_motion_plot(
    samples: MotionSamples,
    path: str | os.PathLike[str],
    report: FeasibilityReport | None = None,
    title: str | None = None,
) -> None:
    """Draw :func:`motion_figure` and write it atomically (format from the extension).

    Raises
    ------
    ResultsFileError
        If the file cannot be written; no partial file is left behind.
    """
    fig = motion_figure(samples, report, title)
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format=os.fspath(path).rsplit(".", 1)[-1].lower())
    finally:
        plt.close(fig)
