"""The simulated UR5 or free camera as a live :class:`~fusionservo.live.robot.Robot`, and its
rendered view as a :class:`~fusionservo.live.camera.Camera`: one episode of ``_core.EnvBatch``
(the Rust loop's own step, as the Gymnasium environment runs it) stepped by the sent twists, so a
live run on the simulator and ``fusionservo servo`` share one code path."""

from __future__ import annotations

import numpy as np

from .. import geometry as g
from ..envs.batch import EpisodeBatch, check_actions
from ..loop.servo import LoopSettings
from .robot import RobotState

#: ``EnvBatch`` needs a tolerance > 0; this one never triggers, so only the loop's own rule
#: (‖twist‖ and pixel MSE) stops an episode as converged, as in ``fusionservo servo``.
LOOP_RULE_ONLY = (1e-300, 1e-300)


class SimRobot:
    """The loop's robot (``settings.robot``: ``ur5`` or ``free``) in ``scene``, its camera at
    ``start`` (6-vector or 4×4), servoing towards ``desired`` (default the scene's reference pose).
    It moves only when sent a twist, by exactly ``settings.dt``; the loop's safety stops
    (``joint_limit``, ``collision``, ``singularity``, ``lost_view``) show in :meth:`state`."""

    def __init__(self, scene, start, settings: LoopSettings | None = None, desired=None):
        self.settings = settings = settings if settings is not None else LoopSettings()
        self.episode = EpisodeBatch(1, scene=scene, settings=settings, tolerance=LOOP_RULE_ONLY, desired=desired)
        start_m = g.pose_to_matrix(np.asarray(start, float)).reshape(4, 4) if np.shape(start) == (6,) else np.asarray(start, float)
        if start_m.shape != (4, 4):
            raise ValueError(f"start must be a pose (6,) or a 4×4 transform, got shape {np.shape(start)}")
        self._d = self.episode.core.reset([0], np.ascontiguousarray(start_m[None], np.float64))
        self.stopped = False
        self.twists_sent = 0

    @property
    def desired_image(self) -> np.ndarray:
        """The simulator's view from the desired pose."""
        return self.episode.desired_image.copy()

    def clock(self) -> float:
        """Simulated time, s: steps taken × dt."""
        return float(self._d["step"][0]) * self.settings.dt

    def image(self) -> np.ndarray:
        """The current rendered view, H×W×3 uint8 RGB."""
        return self._d["image"][0].copy()

    def send_twist(self, camera_twist: np.ndarray, dt: float) -> None:
        if abs(dt - self.settings.dt) > 1e-9 * self.settings.dt:
            raise ValueError(f"the simulator steps by its period {self.settings.dt} s; got a twist for {dt} s "
                             "(run it at --rate 1/dt)")
        if self.stopped or self._d.get("stop", [None])[0] is not None:
            raise RuntimeError("the simulated robot has stopped; it takes no more twists")
        self._d = self.episode.core.step(check_actions(camera_twist, (6,)), np.ones(1, bool))
        self.twists_sent += 1

    def stop(self) -> None:
        self.stopped = True  # a kinematic robot halts at once

    def state(self) -> RobotState:
        d = self._d
        return RobotState(pose=d["pose"][0].copy(), translation_error=float(d["translation_error"][0]),
                          rotation_error=float(d["rotation_error"][0]), pixel_mse=float(d["pixel_mse"][0]),
                          stop_reason=d.get("stop", [None])[0], stop_detail=d.get("detail", [""])[0])


class SimCamera:
    """The simulated robot's rendered view; timestamps are simulated time (:meth:`SimRobot.clock`)."""

    def __init__(self, robot: SimRobot):
        self.robot = robot

    def read(self) -> tuple[np.ndarray, float]:
        return self.robot.image(), self.robot.clock()
