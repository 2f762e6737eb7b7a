"""Imitation by the UR5 on the mobile base (seed 002 §VII.D; issue 15 item 2).

Demonstrations' object trajectories in the world frame (ground truth, or the se(3) network's
estimates moved to the world by ``g_wc = g_wr·g_rc``) → :func:`fusionservo.trajectory.learn_poses`
→ the nominal ``g_wo(t)`` → the UR5 at a new base pose holds the object (grasp ``g_oe``) and
tracks ``g_we(t) = g_wo(t)·g_oe`` (Rust: IK start, damped least squares, joint limits, rapier
collisions; it stops with a reason rather than move wrongly). Modules: ``workcell`` (base pose,
mount, grasp, collision settings), ``track`` (the tracking), ``errors`` (pose errors),
``sources`` (ground truth or network), ``plot``, ``run`` (``fusionservo imitate``).
"""

from .errors import pose_errors, rms_errors
from .run import imitate
from .track import Execution, track
from .workcell import Workcell, axial_grasp

__all__ = ["imitate", "track", "Execution", "Workcell", "axial_grasp", "pose_errors", "rms_errors"]
