"""The UR5 tracking an object's nominal world trajectory while it holds the object (seed 002 §VII.D)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import _core
from .workcell import Workcell


@dataclass(frozen=True)
class Execution:
    """What the arm executed.

    Attributes:
        joints: ``M×6`` joint positions (rad) of the poses tracked, ``M ≤ N``.
        object_poses: ``M×4×4`` the held object's world pose at each, by forward kinematics.
        targets: ``N×4×4`` the object's nominal world poses asked for.
        stop: why the motion ends before the last pose (``None``: every pose tracked).
    """

    joints: np.ndarray
    object_poses: np.ndarray
    targets: np.ndarray
    stop: str | None

    @property
    def complete(self) -> bool:
        return self.stop is None


def track(g_wo: np.ndarray, workcell: Workcell | None = None, dt: float = 1 / 30) -> Execution:
    """Tracks the object's world poses ``g_wo`` ``N×4×4`` (``dt`` s apart) with the UR5 of ``workcell``.

    The first pose is reached by IK (the collision-free solutions, best manipulability first, each
    followed until one tracks every pose), every next one by damped-least-squares steps from the
    last; a pose the flange misses by more than the tolerance (default 2 mm, 0.5°), a joint faster
    than π rad/s, a manipulability below 1e-3, a collision or a joint range that cannot hold the
    path ends the motion there with the reason in :attr:`Execution.stop`; nothing after it runs.

    Raises:
        ValueError: ``g_wo`` is not ``N×4×4`` finite rigid transforms or a setting is invalid.
    """
    workcell = workcell or Workcell()
    g_wo = np.asarray(g_wo, dtype=np.float64)
    if g_wo.ndim != 3 or g_wo.shape[1:] != (4, 4) or len(g_wo) == 0:
        raise ValueError(f"g_wo must be N×4×4 object poses with N ≥ 1, got shape {g_wo.shape}")
    targets = workcell.flange_targets(g_wo)
    out = _core.ur5_track(np.ascontiguousarray(targets.reshape(-1, 16)), {**workcell.tracking, "dt": float(dt)})
    joints = np.asarray(out["joints"])
    flange = _core.ur5_forward(joints).reshape(-1, 4, 4) if len(joints) else np.zeros((0, 4, 4))
    return Execution(joints, workcell.object_poses(flange), g_wo, out["stop"])
