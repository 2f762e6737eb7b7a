"""Keeping a nominal object trajectory out of the table (a departure from seed 002, which tracks
the nominal as learned).

A nominal learned from estimates can put a resting object a centimetre into the table top: the
estimates' errors are as large in height as anywhere else, while the true object cannot go below
the table. The arm would follow it down, and its wrist, level with the object's axis, hits the
table (flip-box, from the accumulated motions: at pose 200 of 415). :func:`rest_on_table` lifts
each pose just enough that the object's lowest vertex is on the table top, and leaves every other
pose, and every orientation, as learned.
"""

from __future__ import annotations

import numpy as np


def rest_on_table(poses: np.ndarray, vertices: np.ndarray, table_z: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``(lifted N×4×4, lift N)``: the object poses ``poses`` (``N×4×4`` ``wTo``) raised along the
    world z by ``lift ≥ 0`` (m) so that no vertex of ``vertices`` (``V×3``, object frame) is below
    the plane ``z = table_z``.

    Raises:
        ValueError: shapes other than ``N×4×4`` and ``V×3`` (V ≥ 1), or non-finite values.
    """
    poses, vertices = np.asarray(poses, dtype=np.float64), np.asarray(vertices, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise ValueError(f"poses must be N×4×4 and vertices V×3 with V ≥ 1, got {poses.shape} and {vertices.shape}")
    if not (np.isfinite(poses).all() and np.isfinite(vertices).all() and np.isfinite(table_z)):
        raise ValueError("poses, vertices and table_z must be finite")
    lowest = (poses[:, 2, :3] @ vertices.T).min(1) + poses[:, 2, 3]
    lift = np.maximum(table_z - lowest, 0.0)
    out = poses.copy()
    out[:, 2, 3] += lift
    return out, lift
