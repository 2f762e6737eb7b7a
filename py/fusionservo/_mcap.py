"""JSON-encoded MCAP logs in the schemas of ``fusionservo servo``'s episode logs (``fusionservo-sim``'s
``mcap_log``; ``live/schemas/`` holds copies of its files, checked equal in the tests), written
from Python with the ``mcap`` package as ``NAME.mcap.partial`` renamed into place when finished,
so a crash never leaves a truncated file under the final name."""

from __future__ import annotations

import base64
import json
import os
from pathlib import Path

import numpy as np

_SCHEMAS = Path(__file__).with_name("live") / "schemas"
#: Joint names of a UR arm, as in Universal Robots' ROS description.
UR_JOINT_NAMES = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]


def stamp(t: float) -> dict:
    """A ``{"sec", "nsec"}`` time of ``t`` seconds."""
    ns = int(round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def pose_fields(m: np.ndarray) -> tuple[dict, dict]:
    """``(position, orientation)`` messages (metres, unit quaternion x y z w) of a 4×4 pose."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(m[:3, :3]).as_quat()
    return {"x": float(m[0, 3]), "y": float(m[1, 3]), "z": float(m[2, 3])}, {"x": x, "y": y, "z": z, "w": w}


def image_message(t: float, image: np.ndarray, frame_id: str) -> dict:
    """A ``foxglove.RawImage`` message: ``rgb8`` of an ``H×W×3`` uint8 image, ``32FC1`` of an
    ``H×W`` depth map (float32 metres, NaN where unknown)."""
    image = np.ascontiguousarray(image)
    h, w = image.shape[:2]
    if image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        encoding, step = "rgb8", 3 * w
    elif image.ndim == 2:
        image, encoding, step = image.astype("<f4"), "32FC1", 4 * w
    else:
        raise ValueError(f"an image is H×W×3 uint8 or an H×W depth map, got {image.shape} {image.dtype}")
    return {"timestamp": stamp(t), "frame_id": frame_id, "width": w, "height": h, "encoding": encoding, "step": step,
            "data": base64.b64encode(image.tobytes()).decode()}


def pose_message(t: float, m: np.ndarray, frame_id: str = "world") -> dict:
    """A ``foxglove.PoseInFrame`` message of a 4×4 pose in ``frame_id``."""
    position, orientation = pose_fields(m)
    return {"timestamp": stamp(t), "frame_id": frame_id, "pose": {"position": position, "orientation": orientation}}


def transform_message(t: float, m: np.ndarray, parent: str, child: str) -> dict:
    """A ``foxglove.FrameTransform`` message: ``child``'s pose ``m`` in ``parent``."""
    position, orientation = pose_fields(m)
    return {"timestamp": stamp(t), "parent_frame_id": parent, "child_frame_id": child, "translation": position, "rotation": orientation}


def joints_message(t: float, step: int, q: np.ndarray) -> dict:
    """A ``fusionservo.JointStates`` message of the UR5's joints ``q`` (rad)."""
    return {"timestamp": stamp(t), "step": step, "names": UR_JOINT_NAMES, "positions": [float(v) for v in q], "velocities": []}


class JsonMcap:
    """An MCAP file at ``path`` whose channels carry JSON in the project's schemas; ``topics`` maps
    each topic to its schema name (e.g. ``"foxglove.RawImage"``)."""

    def __init__(self, path: str | os.PathLike, topics: dict[str, str], library: str):
        from mcap.writer import Writer

        self.path, self.topics = Path(path), dict(topics)
        self.partial = self.path.with_name(self.path.name + ".partial")
        self.file = open(self.partial, "wb")
        self.writer = Writer(self.file)
        self.writer.start(profile="", library=library)
        self.channels: dict[str, int] = {}

    def write(self, topic: str, t: float, message: dict) -> None:
        """Adds ``message`` on ``topic`` at time ``t`` (s); the channel is registered on first use."""
        if topic not in self.channels:
            name = self.topics[topic]
            schema = self.writer.register_schema(name, "jsonschema", (_SCHEMAS / f"{name.split('.')[1]}.json").read_bytes())
            self.channels[topic] = self.writer.register_channel(topic, "json", schema)
        ns = int(round(t * 1e9))
        self.writer.add_message(self.channels[topic], ns, json.dumps(message).encode(), ns)

    def finish(self, name: str, summary: dict) -> Path:
        """Writes ``summary`` as the metadata record ``name``, closes the file and renames it into place."""
        self.writer.add_metadata(name, {k: json.dumps(v, default=float) for k, v in summary.items()})
        self.writer.finish()
        self.file.close()
        os.replace(self.partial, self.path)
        return self.path

    def abandon(self) -> None:
        """Closes and removes the unfinished file."""
        self.file.close()
        self.partial.unlink(missing_ok=True)
