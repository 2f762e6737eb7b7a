"""What the single and the vectorized environments share: the scene, the spaces, the start
sampler, and the ``_core.EnvBatch`` that runs the episodes in Rust (``fusionservo_sim::env``)."""

from __future__ import annotations

import math
import numpy as np
from gymnasium import spaces

from .. import _core
from .. import geometry as g
from ..data.sampler import PoseSampler
from ..loop.servo import SPREADS, LoopSettings

#: Convergence tolerances by name (m, rad): the project's success and strict success.
TOLERANCES = {"success": (0.01, math.radians(1.0)), "strict": (0.001, math.radians(0.1))}
#: What the reward can measure.
REWARDS = ("pose", "pixel")
#: The default step budget (the loop's own is 1000, sized for PBVS to 1 mm / 0.1°).
DEFAULT_MAX_STEPS = 200


def load_scene(scene, size: int):
    """``scene`` as a scene object: a ``Scene`` / ``MeshScene`` as given, or a spec string as
    ``fusionservo servo --scene`` takes it, loaded at ``size``."""
    if not isinstance(scene, str):
        return scene
    from ..data.mesh_scene import MeshScene, is_mesh_spec
    from ..data.scene import Scene

    return MeshScene.load(scene, size) if is_mesh_spec(scene) else Scene.load(scene, size)


class EpisodeBatch:
    """``n`` episodes in ``scene`` towards its reference pose (or ``desired``), run by one
    ``_core.EnvBatch``. ``settings`` are the loop's (robot, dt, speed limits, step budget, …; the
    budget defaults to :data:`DEFAULT_MAX_STEPS`), ``reward`` one of :data:`REWARDS`, ``tolerance``
    a name of :data:`TOLERANCES` or ``(m, rad)``, ``spread`` the start sampler's
    (:func:`fusionservo.loop.servo.start_poses`)."""

    def __init__(self, n: int, scene="builtin:coffee", size: int = 64, settings: LoopSettings | None = None,
                 reward: str = "pose", tolerance="success", spread: str = "dataset", desired=None):
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {reward!r}")
        if spread not in SPREADS:
            raise ValueError(f"spread must be one of {tuple(SPREADS)}, got {spread!r}")
        tol = TOLERANCES.get(tolerance, tolerance) if isinstance(tolerance, str) else tolerance
        if isinstance(tol, str) or np.shape(tol) != (2,):
            raise ValueError(f"tolerance must be one of {tuple(TOLERANCES)} or (metres, radians), got {tolerance!r}")
        self.scene = load_scene(scene, size)
        self.settings = settings if settings is not None else LoopSettings(max_steps=DEFAULT_MAX_STEPS)
        self.spread, self.reward, self.tolerance = spread, reward, (float(tol[0]), float(tol[1]))
        desired_m = g.pose_to_matrix(self.scene.reference_pose if desired is None else desired)
        self.core = _core.EnvBatch(self.scene.core_args(), self.settings.to_core(), np.ascontiguousarray(desired_m, np.float64),
                                   int(n), reward, self.tolerance)
        self.desired_image = self.core.desired_image
        self.desired_image.setflags(write=False)  # observations hand out copies of it
        # start_poses(scene, 1, seed, spread)'s sampler and reference, built once (see draw_start).
        base = PoseSampler()
        self._sampler = PoseSampler(tuple(SPREADS[spread] * s for s in base.sigma), base.bounds, base.max_rejection_rounds)
        self._reference = g.pose_to_matrix(self.scene.reference_pose)

    def observation_space(self) -> spaces.Dict:
        """One episode's observation: the current and the desired RGB images."""
        h, w = self.scene.size
        image = spaces.Box(0, 255, (h, w, 3), np.uint8)
        return spaces.Dict({"current": image, "desired": image})

    def action_space(self) -> spaces.Box:
        """One episode's action: the camera twist (v, ω) in the current camera frame, m/s and rad/s,
        within the loop's speed limits (outside them the loop saturates it)."""
        s = self.settings
        high = np.array([s.v_max] * 3 + [s.w_max] * 3, np.float64)
        return spaces.Box(-high, high, (6,), np.float64)

    def draw_start(self, rng: np.random.Generator) -> np.ndarray:
        """A start pose (4×4) from the project's start sampler, seeded from ``rng``: exactly
        ``pose_to_matrix(start_poses(scene, 1, seed, spread))[0]`` (tested), the same operations
        on the same arrays without their per-call checks (a tenth of the time; resets count in
        the steps/s)."""
        seed = int(rng.integers(2 ** 63))
        delta = _core.pose_to_matrix(self._sampler.perturbations(1, np.random.default_rng([seed, 2]))).reshape(1, 4, 4)
        pose = _core.matrix_to_pose((self._reference @ delta).reshape(1, 16))
        return _core.pose_to_matrix(pose).reshape(4, 4)


def check_actions(actions, shape: tuple[int, ...]) -> np.ndarray:
    """``actions`` of ``shape`` ((6,) or (n, 6)) as a C-contiguous float64 ``(-1, 6)`` array, or ``ValueError``; their values are
    checked by the loop itself (finite, within ±100 per component, as for a controller's command)."""
    a = np.asarray(actions)
    if a.dtype == object or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)) or a.dtype == np.bool_:
        raise ValueError(f"an action must be a camera twist of 6 numbers (v, ω in the camera frame), got dtype {a.dtype}")
    if a.shape != shape:
        raise ValueError(f"actions must have shape {shape} (camera twists v, ω in the camera frame), got {a.shape}")
    return np.ascontiguousarray(a.reshape(-1, 6), np.float64)


def info_of(d: dict, i: int | slice) -> dict:
    """The ``info`` of episode(s) ``i`` from a state dict of ``_core.EnvBatch``."""
    out = {"translation_error": d["translation_error"][i], "rotation_error": d["rotation_error"][i],
           "pixel_mse": d["pixel_mse"][i], "step": d["step"][i], "camera_pose": d["pose"][i]}
    if "stop" in d:
        out["stop_reason"], out["stop_detail"] = d["stop"][i], d["detail"][i]
    return out
