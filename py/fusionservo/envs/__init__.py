"""Gymnasium environments: the closed loop as ``fusionservo/Servo-v0`` (:class:`.servo_env.ServoEnv`)
and its vectorized form (:class:`.vector.ServoVectorEnv`), both stepping the Rust loop through one
binding (``_core.EnvBatch``). Importing this package registers the id, so
``gymnasium.make("fusionservo/Servo-v0")`` works after ``import fusionservo.envs`` (or as
``gymnasium.make("fusionservo.envs:fusionservo/Servo-v0")``), and
``gymnasium.make_vec("fusionservo/Servo-v0", num_envs=N, vectorization_mode="vector_entry_point")``
gives the vectorized one.
"""

import gymnasium

from .servo_env import ServoEnv
from .vector import ServoVectorEnv

#: The registered id.
ENV_ID = "fusionservo/Servo-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="fusionservo.envs.servo_env:ServoEnv",
                       vector_entry_point="fusionservo.envs.vector:ServoVectorEnv")

__all__ = ["ENV_ID", "ServoEnv", "ServoVectorEnv"]
