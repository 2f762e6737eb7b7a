"""What the live runner needs of a robot that carries the camera: it takes camera twists, stops,
and says where the camera is."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass
class RobotState:
    """Where the robot is. ``pose`` is ``wTc`` (4×4, the camera in the robot's world or base frame)
    where the robot knows it; ``joints`` its joint angles (rad) where it has joints. A simulator adds
    ground truth (``translation_error`` m, ``rotation_error`` rad of ``cTc*``, ``pixel_mse``) and its
    own safety stops (``stop_reason``: ``joint_limit``, ``collision``, ``singularity``,
    ``lost_view``, ``converged``, … as in ``fusionservo servo``; ``None`` while it runs)."""

    pose: np.ndarray | None = None
    joints: np.ndarray | None = None
    translation_error: float | None = None
    rotation_error: float | None = None
    pixel_mse: float | None = None
    stop_reason: str | None = None
    stop_detail: str = ""


@runtime_checkable
class Robot(Protocol):
    """A camera carrier commanded by camera twists."""

    def send_twist(self, camera_twist: np.ndarray, dt: float) -> None:
        """Moves the camera with ``camera_twist`` (v, ω: m/s, rad/s, in the current camera frame) for
        the next ``dt`` seconds (the control period)."""

    def stop(self) -> None:
        """Stops all motion now; idempotent."""

    def state(self) -> RobotState:
        """The robot's latest state."""
