"""Plots of an imitation: nominal vs executed object pose per coordinate, and the joint trajectories."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import geometry as g
from .track import Execution


def plot_execution(execution: Execution, dt: float, folder: Path) -> list[Path]:
    """Writes ``object_pose.png`` (x, y, z and roll, pitch, yaw of the object's world pose, nominal
    against executed) and ``joints.png`` into ``folder``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_nom = np.arange(len(execution.targets)) * dt
    t_exe = np.arange(len(execution.joints)) * dt
    nominal, executed = g.matrix_to_pose(execution.targets), g.matrix_to_pose(execution.object_poses)
    # unwrap the Euler angles so a turn through π draws as one curve
    nominal[:, 3:] = np.unwrap(nominal[:, 3:], axis=0)
    if len(executed):
        executed[:, 3:] = np.unwrap(executed[:, 3:], axis=0)
    names = ("x (m)", "y (m)", "z (m)", "roll φ (rad)", "pitch θ (rad)", "yaw ψ (rad)")
    fig, axes = plt.subplots(2, 3, figsize=(13, 6), sharex=True)
    for c, ax in enumerate(axes.flat):
        ax.plot(t_nom, nominal[:, c], "k-", lw=2, alpha=0.4, label="nominal")
        ax.plot(t_exe, executed[:, c], "C1--", lw=1, label="executed")
        ax.set_title(names[c])
    axes[0, 0].legend()
    for ax in axes[1]:
        ax.set_xlabel("t (s)")
    title = "object world pose: nominal vs executed" + (f"\nstopped: {execution.stop}" if execution.stop else "")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    pose_png = folder / "object_pose.png"
    fig.savefig(pose_png, dpi=100)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 4))
    for i in range(6):
        ax.plot(t_exe, execution.joints[:, i] if len(execution.joints) else [], label=f"q{i + 1}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("rad")
    ax.legend(ncol=6, fontsize=8)
    ax.set_title("UR5 joints")
    fig.tight_layout()
    joints_png = folder / "joints.png"
    fig.savefig(joints_png, dpi=100)
    plt.close(fig)
    return [pose_png, joints_png]
