"""Imitation by the UR5 on the mobile base (seed 002 §VII.D; issue 15 item 2).

Demonstrations' object trajectories in the world frame (ground truth, or the se(3) network's
estimates moved to the world by ``g_wc = g_wr·g_rc``) → :func:`fusionservo.trajectory.learn_poses`
→ the nominal ``g_wo(t)`` → the UR5 at a new base pose holds the object (grasp ``g_oe``) and
tracks ``g_we(t) = g_wo(t)·g_oe`` (Rust: IK start, damped least squares, joint limits, rapier
collisions; a step too fast for the wrist is retimed; it stops with a reason rather than move
wrongly), open loop or closed loop (a camera's network estimates of the held object correct the
grasp). Modules: ``workcell`` (base pose, mount, grasp, collision settings), ``track`` (the
tracking, open and closed loop), ``support`` (keeping the nominal out of the table), ``watch`` (the watching camera and the network estimator),
``errors`` (pose errors, registered comparisons), ``sources`` (ground truth, network or
accumulated motions), ``log`` (the MCAP episode log), ``plot``, ``run`` (``fusionservo imitate``).
"""

from .errors import pose_errors, registered_errors, rms_errors
from .run import imitate
from .support import rest_on_table
from .track import Execution, track, track_closed_loop
from .watch import NetworkEstimator, Watcher
from .workcell import Workcell, axial_grasp

__all__ = ["imitate", "track", "track_closed_loop", "Execution", "Workcell", "axial_grasp", "Watcher",
           "NetworkEstimator", "rest_on_table", "pose_errors", "registered_errors", "rms_errors"]
