"""``fusionservo/Servo-v0``: one closed-loop servo episode as a Gymnasium environment.

Observation: ``{"current", "desired"}``, H×W×3 uint8 RGB views (no early-fusion maps: SURF maps
cost milliseconds per step, more than the step itself; compute them from the images if a policy
needs them). Action: the camera twist (v, ω) in the current camera frame, a ``Box`` at the
loop's speed limits; the loop saturates a larger one by whole-twist scaling, and rejects — with
``ValueError``, nothing moved — a non-finite one or one beyond ±100 per component, as it rejects a
controller's command; an action of another shape is rejected too. Reward: the decrease, over the
step, of the pose error ``‖t‖/1 cm + θ/1°`` of ``cTc*`` (``reward="pose"``) or of the RMS pixel
error ``√MSE`` (``reward="pixel"``, images only); 0 for a step that stops without moving.
``terminated``: converged (translation and rotation errors within ``tolerance``, by default the
project's success, 1 cm and 1°; or the loop's own convergence), diverged, or a stop of the robot
(joint limit, collision, singularity) or of the view (``lost_view``). ``truncated``: the step
budget ran out. ``info``: ``translation_error`` (m), ``rotation_error`` (rad), ``pixel_mse``,
``step``, ``camera_pose`` (wTc) and, after a step, ``stop_reason`` (None while running) and
``stop_detail``. ``reset(seed=…)`` draws the start from the project's start sampler
(:func:`fusionservo.loop.servo.start_poses`), or takes ``options={"start": pose}``; the same seed
gives the same episode, bit for bit.
"""

from __future__ import annotations

import gymnasium
import numpy as np

from .. import geometry as g
from .batch import EpisodeBatch, check_actions, info_of


class ServoEnv(gymnasium.Env):
    """One episode of the Rust servo loop (a batch of one of ``_core.EnvBatch``); arguments as
    :class:`fusionservo.envs.batch.EpisodeBatch` takes them: ``scene`` (a spec such as
    ``"builtin:coffee"``, or a scene object), ``size``, ``settings``
    (:class:`fusionservo.loop.servo.LoopSettings`: robot ``ur5`` or ``free``, dt, limits, step
    budget), ``reward`` (``pose`` | ``pixel``), ``tolerance`` (``success`` | ``strict`` | (m, rad)),
    ``spread`` (``dataset`` | ``wide`` | ``large``) and ``desired`` (pose, default the scene's
    reference)."""

    metadata = {"render_modes": []}

    def __init__(self, **kwargs):
        self.episodes = EpisodeBatch(1, **kwargs)
        self.observation_space = self.episodes.observation_space()
        self.action_space = self.episodes.action_space()

    def _observation(self, d: dict) -> dict:
        return {"current": d["image"][0], "desired": self.episodes.desired_image.copy()}  # fresh arrays each call

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        start = (options or {}).get("start")
        start = self.episodes.draw_start(self.np_random) if start is None else g.pose_to_matrix(start).reshape(4, 4)
        d = self.episodes.core.reset([0], np.ascontiguousarray(start[None], np.float64))
        return self._observation(d), info_of(d, 0)

    def step(self, action):
        d = self.episodes.core.step(check_actions(action, (6,)), np.ones(1, bool))
        return self._observation(d), float(d["reward"][0]), bool(d["terminated"][0]), bool(d["truncated"][0]), info_of(d, 0)
