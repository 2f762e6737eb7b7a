"""Plots of an imitation: nominal vs executed object pose per coordinate, and the joint trajectories."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import geometry as g
from .track import Execution


def plot_execution(execution: Execution, folder: Path) -> list[Path]:
    """Writes ``object_pose.png`` (x, y, z and roll, pitch, yaw of the object's world pose per
    nominal step, nominal against executed, and the camera's estimates in a closed loop) and
    ``joints.png`` (the joints over the executed time, retimed steps included) into ``folder``;
    returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps, t_exe = np.arange(len(execution.targets)), execution.times
    curves = [g.matrix_to_pose(p) for p in (execution.targets, execution.object_poses,
                                            execution.estimates if execution.estimates is not None else np.zeros((0, 4, 4)))]
    for c in curves:  # unwrap the Euler angles so a turn through π draws as one curve
        if len(c):
            c[:, 3:] = np.unwrap(c[:, 3:], axis=0)
    nominal, executed, estimated = curves
    names = ("x (m)", "y (m)", "z (m)", "roll φ (rad)", "pitch θ (rad)", "yaw ψ (rad)")
    fig, axes = plt.subplots(2, 3, figsize=(13, 6), sharex=True)
    for c, ax in enumerate(axes.flat):
        ax.plot(steps, nominal[:, c], "k-", lw=2, alpha=0.4, label="nominal")
        ax.plot(steps[: len(executed)], executed[:, c], "C1--", lw=1, label="executed")
        if len(estimated):
            ax.plot(steps[: len(estimated)], estimated[:, c], "C0.", ms=2, label="camera estimate")
        ax.set_title(names[c])
    axes[0, 0].legend()
    for ax in axes[1]:
        ax.set_xlabel("nominal step")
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
