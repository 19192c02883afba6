"""PNG plots of a trajectory: tip path (planned vs predicted), actuator values over time, and
backbone shape snapshots."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from planner.fileio import atomic_savefig  # noqa: E402
from planner.trajectory import Trajectory  # noqa: E402


def plot_trajectory(traj: Trajectory, path: str | Path) -> Path:
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    ax = axes[0]
    planned, predicted = traj.tip_planned * 1e3, traj.tip_predicted * 1e3
    ax.plot(planned[:, 0], planned[:, 1], "k--", lw=1.5, label="demanded")
    ax.plot(predicted[:, 0], predicted[:, 1], "C0", lw=1.2, label=f"predicted ({traj.model})")
    ax.set_xlabel("tip x [mm]")
    ax.set_ylabel("tip y [mm]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("tip path (base frame)")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)

    ax = axes[1]
    if traj.efforts is not None:
        for i, name in enumerate(traj.joint_names):
            ax.plot(traj.time, traj.efforts[:, i], label=name)
        ax.set_ylabel("tension [N]")
        lo = traj.limits.get("min_tension")
        if lo is not None:
            ax.axhline(np.min(lo), color="r", lw=0.8, ls=":", label="preload")
    elif traj.positions is not None:
        for i, name in enumerate(traj.joint_names):
            ax.plot(traj.time, traj.positions[:, i] * 1e3, label=name)
        ax.set_ylabel("tendon displacement [mm] (+ = pulled)")
    ax.set_xlabel("time [s]")
    ax.set_title("actuators")
    ax.legend(loc="best", fontsize=7, ncol=2)
    ax.grid(alpha=0.3)

    ax = axes[2]
    for snap in traj.shapes:
        p = np.asarray(snap["positions"]) * 1e3
        ax.plot(p[:, 0], p[:, 2], label=f"t = {snap['time']:.1f} s")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("z [mm] (along the base axis)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title("backbone snapshots (x-z view)")
    ax.legend(loc="best", fontsize=7)
    ax.grid(alpha=0.3)
    fig.suptitle(f"{traj.robot}: {traj.duration:.1f} s trajectory, model {traj.model}")
    fig.tight_layout()
    out = atomic_savefig(fig, path, dpi=110)
    plt.close(fig)
    return out


def plot_tip_paths_and_tensions(path: str | Path, times, tensions, names, paths: list[tuple],
                                title: str = "tip path (base frame)", size=(11, 4.5)) -> Path:
    """Two panels used by ``crp simulate`` and ``crp track``: tip paths in the base x-y plane
    (``paths``: (tips (N, 3), matplotlib style, label) each; a style "o" marks one point) and the
    tendon tensions over time."""
    fig, (a, b) = plt.subplots(1, 2, figsize=size)
    for tips, style, label in paths:
        tips = np.atleast_2d(tips)
        a.plot(tips[:, 0] * 1e3, tips[:, 1] * 1e3, style, label=label, **({"lw": 2} if style == "k--" else {}))
    a.set_xlabel("x (mm)")
    a.set_ylabel("y (mm)")
    a.set_aspect("equal", adjustable="datalim")
    a.set_title(title)
    a.legend()
    for i, name in enumerate(names):
        b.plot(times, tensions[:, i], label=name)
    b.set_xlabel("time (s)")
    b.set_ylabel("tension (N)")
    b.legend()
    fig.tight_layout()
    out = atomic_savefig(fig, path, dpi=100)
    plt.close(fig)
    return out
