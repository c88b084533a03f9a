"""The figure of one learn step: this trial's error, the correction, the learning curve."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from tumourmimic.io.atomic import atomic_path

_COLORS = ("tab:blue", "tab:orange", "tab:green")


def plot_learn_step(path: str | Path, plan: Any, x_meas: np.ndarray, x_d_now: np.ndarray,
                    x_d_next: np.ndarray, curve: list[dict[str, Any]], trial: int) -> None:
    """Write ``learn_NNN.png``.

    Top: measured cylinder error ``x_ref - x_meas`` of this trial per cylinder, mm.
    Middle: the correction ``x_d - x_ref`` of this trial (dashed) and of the next (solid).
    Bottom: RMS error per trial so far, measured end effector (or the worst cylinder when
    no kinematics were given) and, when recorded, the true end effector.
    """
    t = np.arange(plan.n_samples) * plan.dt_s
    fig, (ax_e, ax_c, ax_l) = plt.subplots(3, 1, figsize=(10, 8.5),
                                           height_ratios=[2, 2, 1.6])
    e = (plan.x_ref[0] - x_meas) * 1e3
    for i in range(3):
        ax_e.plot(t, e[:, i], color=_COLORS[i], lw=0.7, label=f"cylinder {i + 1}")
    unscored = ~plan.scored
    if unscored.any():
        ax_e.fill_between(t, 0, 1, where=unscored, color="0.85", alpha=0.6,
                          transform=ax_e.get_xaxis_transform(), label="not scored")
    ax_e.set_ylabel("x_ref - x_meas [mm]")
    ax_e.set_title(f"trial {trial}: measured cylinder error")
    ax_e.legend(loc="upper right", fontsize=8, ncol=4)
    ax_e.grid(alpha=0.3)
    for i in range(3):
        ax_c.plot(t, (x_d_now[0, :, i] - plan.x_ref[0, :, i]) * 1e3, "--", color=_COLORS[i],
                  lw=0.8, alpha=0.7)
        ax_c.plot(t, (x_d_next[0, :, i] - plan.x_ref[0, :, i]) * 1e3, color=_COLORS[i],
                  lw=0.9, label=f"cylinder {i + 1}")
    ax_c.set_ylabel("x_d - x_ref [mm]")
    ax_c.set_xlabel("time in the trial [s]")
    ax_c.set_title(f"correction: trial {trial} (dashed) and trial {trial + 1} (solid)")
    ax_c.legend(loc="upper right", fontsize=8, ncol=3)
    ax_c.grid(alpha=0.3)
    trials = np.arange(1, len(curve) + 1)
    key = "end_effector" if "end_effector" in curve[-1]["rms_mm"] else None
    meas = [c["rms_mm"][key] if key else max(c["rms_mm"].values()) for c in curve]
    ax_l.plot(trials, meas, "o-", color="tab:purple",
                  label="measured end effector" if key else "measured, worst cylinder")
    if all("true" in c for c in curve):
        ax_l.plot(trials, [c["true"]["rms_mm"] for c in curve], "s-", color="k",
                      label="true end effector (twin)")
    ax_l.set_xlabel("trial")
    ax_l.set_ylabel("RMS 3D [mm]")
    ax_l.set_xticks(trials)
    ax_l.set_title("learning curve (scored samples)")
    ax_l.legend(fontsize=8)
    top = max(meas + ([c["true"]["rms_mm"] for c in curve if "true" in c]))
    ax_l.set_ylim(0.0, 1.25 * top)
    ax_l.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
