"""Controllers of the live runner, ``(current, desired, state) → camera twist``: the ground-truth
oracles on the simulator (``pbvs``, ``ibvs``) and learned policies on any robot."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .. import _core
from .. import geometry as g
from .robot import RobotState

#: Oracles that read the camera pose relative to the desired one: only the simulator knows it.
GROUND_TRUTH = ("pbvs", "ibvs")


class Pbvs:
    """PBVS (seed 001 eq. 15, the loop's ``pbvs``) towards ``desired_pose`` (4×4 ``wTc*``) with gain ``lam``."""

    def __init__(self, desired_pose: np.ndarray, lam: float):
        self.desired, self.lam = np.ascontiguousarray(desired_pose, np.float64).reshape(1, 16), np.array([[float(lam)]])

    def __call__(self, current: np.ndarray, desired: np.ndarray, state: RobotState) -> np.ndarray:
        return _core.pbvs_velocity(np.ascontiguousarray(state.pose, np.float64).reshape(1, 16), self.desired, self.lam)[0]


class Ibvs:
    """IBVS on the corners of a ``side`` m square where the scene's reference optical axis meets its
    plane (the loop's ``ibvs``, ViSP's ``tutorial-ibvs-4pts``), projected with the ground-truth poses."""

    def __init__(self, scene, desired_pose: np.ndarray, lam: float, side: float = 0.2):
        ref = g.pose_to_matrix(scene.reference_pose)
        n, origin, axis = np.asarray(scene.plane_normal, float), ref[:3, 3], ref[:3, 2]
        centre = origin + axis * ((scene.plane_distance - n @ origin) / (n @ axis))
        helper = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
        a = np.cross(n, helper)
        a *= side / 2 / np.linalg.norm(a)
        b = np.cross(n, a)
        self.corners = np.array([centre - a - b, centre + a - b, centre + a + b, centre - a + b])
        self.desired, self.lam = self._project(desired_pose), np.array([[float(lam)]])

    def _project(self, w_T_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c_T_w = np.linalg.inv(w_T_c)
        q = self.corners @ c_T_w[:3, :3].T + c_T_w[:3, 3]
        if np.any(q[:, 2] <= 1e-6):
            raise ValueError(f"an IBVS target point is behind the camera (depths {q[:, 2].round(4).tolist()} m)")
        return (q[:, :2] / q[:, 2:]).reshape(1, 8), np.ascontiguousarray(q[:, 2].reshape(1, 4))

    def __call__(self, current: np.ndarray, desired: np.ndarray, state: RobotState) -> np.ndarray:
        (s, z), (sd, zd) = self._project(state.pose), self.desired
        return _core.ibvs_velocity(s, sd, z, zd, self.lam, "current")[0]


class ImageController:
    """An image-only controller ``(current, desired) → twist`` (a policy) as the runner calls it."""

    def __init__(self, controller: Callable[[np.ndarray, np.ndarray], np.ndarray]):
        self.controller = controller
        self.name = getattr(controller, "name", "policy")

    def __call__(self, current: np.ndarray, desired: np.ndarray, state: RobotState) -> np.ndarray:
        return self.controller(current, desired)


def make_controller(spec: str, simulated: bool, scene=None, desired_pose=None, lam: float = 0.25):
    """The controller of ``fusionservo live --controller``: ``pbvs`` / ``ibvs`` (``simulated`` only:
    they read ground-truth poses) or a ``.onnx`` / ``.pt`` policy file."""
    if spec in GROUND_TRUTH:
        if not simulated:
            raise ValueError(f"--controller {spec} reads the camera pose relative to the desired one (ground truth), which "
                             "only --robot sim knows; on a real arm use a policy (POLICY.onnx). IBVS on a real camera would "
                             "need image points tracked in the live frames, which fusionservo does not extract")
        return Pbvs(desired_pose, lam) if spec == "pbvs" else Ibvs(scene, desired_pose, lam)
    if spec.endswith((".onnx", ".pt")):
        from ..loop.servo import load_controller

        return ImageController(load_controller(spec))
    raise ValueError(f"--controller must be pbvs, ibvs (with --robot sim) or a .onnx / .pt policy file, got {spec!r}")
