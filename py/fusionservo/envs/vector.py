"""The vectorized servo environment: ``num_envs`` episodes of ``fusionservo/Servo-v0`` stepped in
one Rust call (in parallel, without the GIL), with Gymnasium's next-step autoreset — an episode
that ended is reset by the following ``step``, whose action for it is ignored (reward 0, neither
terminated nor truncated), as ``SyncVectorEnv`` does. Seeded with ``seed``, episode i draws its
starts exactly as ``ServoEnv`` seeded with ``seed + i`` does, so both give the same episodes.
"""

from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .batch import EpisodeBatch, check_actions, info_of


class ServoVectorEnv(VectorEnv):
    """``num_envs`` servo episodes; the other arguments are :class:`fusionservo.envs.servo_env.ServoEnv`'s.
    ``infos`` hold every key of ``ServoEnv``'s ``info`` as an array over the episodes. The
    observation's ``current`` is a new array each call; its ``desired`` is one read-only array
    shared by every call (the desired views never change): copy it to write into it."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int, **kwargs):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer ≥ 1, got {num_envs!r}")
        self.num_envs = int(num_envs)
        self.episodes = EpisodeBatch(self.num_envs, **kwargs)
        self.single_observation_space = self.episodes.observation_space()
        self.single_action_space = self.episodes.action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        # One read-only array for every call: the desired views never change, so none is copied per step.
        self._desired = np.ascontiguousarray(np.broadcast_to(self.episodes.desired_image, (self.num_envs, *self.episodes.desired_image.shape)))
        self._desired.flags.writeable = False
        self._rngs = [seeding.np_random()[0] for _ in range(self.num_envs)]
        self._autoreset = np.zeros(self.num_envs, bool)

    def _observation(self, d: dict) -> dict:
        return {"current": d["image"], "desired": self._desired}  # "current" fresh each call

    def _infos(self, d: dict) -> dict:
        info = info_of(d, slice(None))
        everyone = np.ones(self.num_envs, bool)
        for key in list(info):
            if isinstance(info[key], list):
                column = np.empty(self.num_envs, object)
                column[:] = info[key]
                info[key] = column
            info["_" + key] = everyone.copy()
        return info

    def _reset(self, indices: np.ndarray) -> dict:
        starts = np.stack([self.episodes.draw_start(self._rngs[i]) for i in indices])
        return self.episodes.core.reset([int(i) for i in indices], np.ascontiguousarray(starts, np.float64))

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        super().reset(seed=seed)
        seeds = [None if seed is None else seed + i for i in range(self.num_envs)] if not isinstance(seed, list) else seed
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed must be an int, None or a list of {self.num_envs} seeds, got {len(seeds)}")
        for i, s in enumerate(seeds):
            if s is not None or seed is None:
                self._rngs[i] = seeding.np_random(s)[0]
        d = self._reset(np.arange(self.num_envs))
        self._autoreset[:] = False
        return self._observation(d), self._infos(d)

    def step(self, actions):
        actions = check_actions(actions, (self.num_envs, 6))
        if self._autoreset.any():
            self._reset(np.flatnonzero(self._autoreset))
        d = self.episodes.core.step(actions, ~self._autoreset)
        self._autoreset = d["terminated"] | d["truncated"]
        return self._observation(d), d["reward"], d["terminated"], d["truncated"], self._infos(d)
