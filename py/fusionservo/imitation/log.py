"""The imitation's MCAP episode log (``OUT/episode.mcap``), in the schemas of ``fusionservo servo``'s logs.

Topics, one message per executed pose at its time (``Execution.times``):

- ``/camera/image``, ``/camera/depth`` (``foxglove.RawImage``, ``rgb8`` and ``32FC1`` metres with
  NaN where the sensor lost depth): the watching camera's frame of the held object, every
  ``image_every``-th pose;
- ``/object/pose`` (``foxglove.PoseInFrame``, world): where the object truly is;
  ``/object/nominal``: the nominal pose asked for; ``/object/estimate``: the camera's estimate
  (closed loop only);
- ``/robot/joint_states`` (``fusionservo.JointStates``): the UR5's joints;
- ``/tf`` (``foxglove.FrameTransform``): ``world → object`` at every pose, ``world → camera`` and
  ``world → ur5_base`` once at the start;
- the summary as the metadata record ``fusionservo.imitate``.
"""

from __future__ import annotations

import os
from pathlib import Path

from .._mcap import JsonMcap, image_message, joints_message, pose_message, transform_message
from .track import Execution
from .watch import Watcher
from .workcell import Workcell

TOPICS = {"/camera/image": "foxglove.RawImage", "/camera/depth": "foxglove.RawImage", "/object/pose": "foxglove.PoseInFrame",
          "/object/nominal": "foxglove.PoseInFrame", "/object/estimate": "foxglove.PoseInFrame",
          "/robot/joint_states": "fusionservo.JointStates", "/tf": "foxglove.FrameTransform"}


def write_log(path: str | os.PathLike, execution: Execution, watcher: Watcher, workcell: Workcell, summary: dict,
              image_every: int = 1) -> Path:
    """Writes the log of ``execution`` (module docstring) to ``path``; returns it."""
    if image_every < 1:
        raise ValueError(f"image_every must be ≥ 1, got {image_every}")
    log = JsonMcap(path, TOPICS, "fusionservo imitate")
    try:
        log.write("/tf", 0.0, transform_message(0.0, watcher.g_wc, "world", "camera"))
        log.write("/tf", 0.0, transform_message(0.0, workcell.g_wb, "world", "ur5_base"))
        for i, (t, q, pose) in enumerate(zip(execution.times, execution.joints, execution.object_poses)):
            t = float(t)
            if i % image_every == 0:
                rgb, depth, _ = watcher.frame(i, pose)
                log.write("/camera/image", t, image_message(t, rgb, "camera"))
                log.write("/camera/depth", t, image_message(t, depth, "camera"))
            log.write("/object/pose", t, pose_message(t, pose))
            log.write("/object/nominal", t, pose_message(t, execution.targets[i]))
            if execution.estimates is not None:
                log.write("/object/estimate", t, pose_message(t, execution.estimates[i]))
            log.write("/robot/joint_states", t, joints_message(t, i, q))
            log.write("/tf", t, transform_message(t, pose, "world", "object"))
        return log.finish("fusionservo.imitate", summary)
    except BaseException:
        log.abandon()
        raise
