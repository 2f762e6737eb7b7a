"""Pose errors between trajectories: position (m) and rotation angle (rad), per pose and as RMS."""

from __future__ import annotations

import numpy as np

from .. import geometry as g


def pose_errors(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position distance (m) and rotation angle of ``R_aᵀ·R_b`` (rad), each ``(N,)``, of poses ``a``, ``b`` ``N×4×4``."""
    dp = np.linalg.norm(a[:, :3, 3] - b[:, :3, 3], axis=1)
    angle = np.linalg.norm(g.so3_log(np.swapaxes(a[:, :3, :3], 1, 2) @ b[:, :3, :3]), axis=1)
    return dp, angle


def rms_errors(a: np.ndarray, b: np.ndarray) -> dict:
    """``{"position_m", "rotation_rad"}``: the RMS of :func:`pose_errors`, and their maxima."""
    dp, angle = pose_errors(a, b)
    return {"position_m": float(np.sqrt(np.mean(dp**2))), "rotation_rad": float(np.sqrt(np.mean(angle**2))),
            "max_position_m": float(dp.max()), "max_rotation_rad": float(angle.max())}
