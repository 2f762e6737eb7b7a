"""The live runner's MCAP log: the topics and JSON schemas of ``fusionservo servo``'s episode logs
(``fusionservo-sim``'s ``mcap_log``; ``schemas/`` holds copies of its files, checked equal in the
tests), written by :class:`fusionservo._mcap.JsonMcap` as ``NAME.mcap.partial`` renamed when done.

``/camera/image`` every ``image_every``-th step; ``/servo/twist`` every step (``applied`` is what
was sent, zeros in a dry run); ``/camera/pose`` and ``/tf`` where the robot knows the camera pose;
``/servo/errors`` where there is ground truth (the simulator); ``/robot/joint_states`` where the
robot has joints; the run's summary as the metadata record ``fusionservo.live``."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .._mcap import JsonMcap, image_message, joints_message, pose_message, stamp, transform_message
from .robot import RobotState

#: Topic → schema name, as in ``fusionservo servo``'s logs.
TOPICS = {"/camera/image": "foxglove.RawImage", "/camera/pose": "foxglove.PoseInFrame", "/tf": "foxglove.FrameTransform",
          "/servo/twist": "fusionservo.ServoTwist", "/servo/errors": "fusionservo.ServoErrors",
          "/robot/joint_states": "fusionservo.JointStates"}


def _twist(t: np.ndarray) -> dict:
    return dict(zip(("vx", "vy", "vz", "wx", "wy", "wz"), (float(v) for v in t)))


class LiveLog:
    """An MCAP file at ``path`` for one live run; :meth:`step` per control step, :meth:`finish` at the end."""

    def __init__(self, path: str | os.PathLike, image_every: int = 1):
        if image_every < 1:
            raise ValueError(f"image_every must be ≥ 1, got {image_every}")
        self.path, self.image_every = Path(path), image_every
        self.log = JsonMcap(path, TOPICS, "fusionservo live")

    def step(self, step: int, t: float, image: np.ndarray, commanded: np.ndarray, applied: np.ndarray, state: RobotState) -> None:
        """Logs control step ``step`` at time ``t`` (s): the frame it used, the twist it computed and sent, the robot's state."""
        write, time = self.log.write, stamp(t)
        if step % self.image_every == 0:
            write("/camera/image", t, image_message(t, image, "camera"))
        write("/servo/twist", t, {"timestamp": time, "step": step, "frame_id": "camera",
                                  "commanded": _twist(commanded), "applied": _twist(applied)})
        if state.pose is not None:
            write("/camera/pose", t, pose_message(t, state.pose))
            write("/tf", t, transform_message(t, state.pose, "world", "camera"))
        if state.translation_error is not None:
            write("/servo/errors", t, {"timestamp": time, "step": step, "translation_error_m": state.translation_error,
                                       "rotation_error_rad": state.rotation_error, "pixel_mse": state.pixel_mse})
        if state.joints is not None:
            write("/robot/joint_states", t, joints_message(t, step, state.joints))

    def finish(self, summary: dict) -> Path:
        """Writes ``summary`` as the metadata record, closes the file and renames it into place."""
        return self.log.finish("fusionservo.live", summary)

    def abandon(self) -> None:
        """Closes and removes the unfinished file."""
        self.log.abandon()
