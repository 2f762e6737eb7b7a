"""The live runner's MCAP log: the topics and JSON schemas of ``fusionservo servo``'s episode logs
(``fusionservo-sim``'s ``mcap_log``; ``schemas/`` holds copies of its files, checked equal in the
tests), written from Python with the ``mcap`` package, as ``NAME.mcap.partial`` renamed when done.

``/camera/image`` every ``image_every``-th step; ``/servo/twist`` every step (``applied`` is what
was sent, zeros in a dry run); ``/camera/pose`` and ``/tf`` where the robot knows the camera pose;
``/servo/errors`` where there is ground truth (the simulator); ``/robot/joint_states`` where the
robot has joints; the run's summary as the metadata record ``fusionservo.live``."""

from __future__ import annotations

import base64
import json
import os
from pathlib import Path

import numpy as np

from .robot import RobotState

#: Topic → schema name, as in ``fusionservo servo``'s logs.
TOPICS = {"/camera/image": "foxglove.RawImage", "/camera/pose": "foxglove.PoseInFrame", "/tf": "foxglove.FrameTransform",
          "/servo/twist": "fusionservo.ServoTwist", "/servo/errors": "fusionservo.ServoErrors",
          "/robot/joint_states": "fusionservo.JointStates"}
#: Joint names of a UR arm, as in Universal Robots' ROS description.
UR_JOINT_NAMES = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
_SCHEMAS = Path(__file__).with_name("schemas")


def _time(t: float) -> dict:
    ns = int(round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pose(m: np.ndarray) -> tuple[dict, dict]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(m[:3, :3]).as_quat()
    return {"x": float(m[0, 3]), "y": float(m[1, 3]), "z": float(m[2, 3])}, {"x": x, "y": y, "z": z, "w": w}


def _twist(t: np.ndarray) -> dict:
    return dict(zip(("vx", "vy", "vz", "wx", "wy", "wz"), (float(v) for v in t)))


class LiveLog:
    """An MCAP file at ``path`` for one live run; :meth:`step` per control step, :meth:`finish` at the end."""

    def __init__(self, path: str | os.PathLike, image_every: int = 1):
        from mcap.writer import Writer

        if image_every < 1:
            raise ValueError(f"image_every must be ≥ 1, got {image_every}")
        self.path, self.image_every = Path(path), image_every
        self.partial = self.path.with_name(self.path.name + ".partial")
        self.file = open(self.partial, "wb")
        self.writer = Writer(self.file)
        self.writer.start(profile="", library="fusionservo live")
        self.channels: dict[str, int] = {}

    def _write(self, topic: str, t: float, message: dict) -> None:
        if topic not in self.channels:
            name = TOPICS[topic]
            schema = self.writer.register_schema(name, "jsonschema", (_SCHEMAS / f"{name.split('.')[1]}.json").read_bytes())
            self.channels[topic] = self.writer.register_channel(topic, "json", schema)
        ns = int(round(t * 1e9))
        self.writer.add_message(self.channels[topic], ns, json.dumps(message).encode(), ns)

    def step(self, step: int, t: float, image: np.ndarray, commanded: np.ndarray, applied: np.ndarray, state: RobotState) -> None:
        """Logs control step ``step`` at time ``t`` (s): the frame it used, the twist it computed and sent, the robot's state."""
        stamp = _time(t)
        if step % self.image_every == 0:
            h, w = image.shape[:2]
            self._write("/camera/image", t, {"timestamp": stamp, "frame_id": "camera", "width": w, "height": h, "encoding": "rgb8",
                                             "step": 3 * w, "data": base64.b64encode(np.ascontiguousarray(image).tobytes()).decode()})
        self._write("/servo/twist", t, {"timestamp": stamp, "step": step, "frame_id": "camera",
                                        "commanded": _twist(commanded), "applied": _twist(applied)})
        if state.pose is not None:
            position, orientation = _pose(state.pose)
            self._write("/camera/pose", t, {"timestamp": stamp, "frame_id": "world",
                                            "pose": {"position": position, "orientation": orientation}})
            self._write("/tf", t, {"timestamp": stamp, "parent_frame_id": "world", "child_frame_id": "camera",
                                   "translation": position, "rotation": orientation})
        if state.translation_error is not None:
            self._write("/servo/errors", t, {"timestamp": stamp, "step": step, "translation_error_m": state.translation_error,
                                             "rotation_error_rad": state.rotation_error, "pixel_mse": state.pixel_mse})
        if state.joints is not None:
            self._write("/robot/joint_states", t, {"timestamp": stamp, "step": step, "names": UR_JOINT_NAMES,
                                                   "positions": [float(q) for q in state.joints], "velocities": []})

    def finish(self, summary: dict) -> Path:
        """Writes ``summary`` as the metadata record, closes the file and renames it into place."""
        self.writer.add_metadata("fusionservo.live", {k: json.dumps(v, default=float) for k, v in summary.items()})
        self.writer.finish()
        self.file.close()
        os.replace(self.partial, self.path)
        return self.path

    def abandon(self) -> None:
        """Closes and removes the unfinished file."""
        self.file.close()
        self.partial.unlink(missing_ok=True)
