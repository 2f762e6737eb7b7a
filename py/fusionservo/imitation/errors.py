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


def registered_errors(a: np.ndarray, a_alignment: list, b: np.ndarray, b_alignment: list, steps: int | None = None) -> dict | None:
    """:func:`rms_errors` of two trajectories learned on their own hidden time axes, registered in
    time by the demonstrations they were learned from: each sample ``j`` of each demonstration
    pairs ``a[τ_a(j)]`` with ``b[τ_b(j)]`` (``a_alignment``, ``b_alignment``: per demonstration the
    hidden index of each sample in ``a`` and in ``b``). Only the pairs with ``τ_a(j) < steps``
    count (``a`` executed up to there); ``None`` when none does."""
    ia, ib = np.concatenate(a_alignment), np.concatenate(b_alignment)
    if len(ia) != len(ib):
        raise ValueError(f"the two alignments cover {len(ia)} and {len(ib)} samples: they must come from the same demonstrations")
    keep = ia < (len(a) if steps is None else steps)
    return rms_errors(a[ia[keep]], b[ib[keep]]) if keep.any() else None
