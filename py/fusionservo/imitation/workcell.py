"""Where the imitating robot stands and how it holds the object (seed 002 §VII.D).

World frame: the demonstrations' (the table top is ``z = 0``, the floor ``z = −0.75``). The
mobile base stands on the floor at ``g_wr``; the UR5's base sits on it at ``g_rb``, level with
the table top (``g_wb = g_wr·g_rb``); the gripper holds the object rigidly, the flange at
``g_oe`` in the object's frame, so tracking the object's nominal ``g_wo(t)`` means tracking the
flange at ``g_we(t) = g_wo(t)·g_oe``, i.e. ``g_be(t) = g_wb⁻¹·g_wo(t)·g_oe`` in the UR5 base frame.

Defaults, for the flip-box (box 0.20 × 0.14 × 0.10 m rolled about its long axis x):

- ``g_wr``: on the table's −x side, 0.95 m from its centre, facing +x (a viewpoint none of the
  demonstrations used: they stood at −35°, 0° and 35° about −y);
- ``g_rb``: 0.30 m ahead of the base's origin, 0.75 m up (the table's height);
- ``g_oe``: the axial grasp: the tool axis along the box's x axis, the flange 0.16 m behind the
  box's centre (0.05 m of gripper body and 0.01 m of fingers past its −x end face), the flange's
  y axis along the box's −z; the box's roll is then joint 6 alone, starting near ±π so that the
  task's 2π of roll fits joint 6's ±2π (with the flange y along +z it starts at 0 and ends just
  past 2π: measured, the path stops at pose 390 of 415).
- collision world (rapier, UR5 base frame): the table top at ``z = 0``; the gripper body is the
  collision world's camera box (0.09 × 0.04 × 0.05 m between the flange and the grasp); the wrist
  capsules' radii 0.0375 m (Ø 75 mm) and a 5 mm margin: the box's axis is 0.05 m above the
  table when it lies there, which the defaults (0.045 m + 0.01 m) would count as a collision.
  The held object is a collider once :meth:`Workcell.holding` has been given its mesh (``imitate``
  does): the box bounding its vertices in its own frame, on the flange where the true hold puts
  it, tested against links 1–5 (not the gripper that holds it, nor the table it rests on).
- ``grasp_error``: identity. The hold the arm really has is ``g_oe·grasp_error``: a disturbance
  the open loop cannot see (the object's pose follows from the joints and the assumed grasp) and
  the closed loop estimates from its camera (:func:`.track.track_closed_loop`).
- ``tracking["retime"]``: a step too fast for the joint speed limit takes the time its fastest
  joint needs instead of ending the motion (the poses are the same, reached later).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from .. import geometry as g


def _pose(x: float, y: float, z: float, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    return g.pose_to_matrix(np.array([x, y, z, roll, pitch, yaw], dtype=float))


def axial_grasp(distance: float = 0.16) -> np.ndarray:
    """``g_oe``: the flange on the object's −x axis at ``distance``, tool axis z along the object's +x, flange y along its −z."""
    grasp = np.eye(4)
    grasp[:3, :3] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]
    grasp[0, 3] = -distance
    return grasp


@dataclass(frozen=True)
class Workcell:
    """The imitating robot's placement, grasp and collision settings (module docstring).

    Attributes:
        g_wr: ``4×4`` the mobile base in the world.
        g_rb: ``4×4`` the UR5's base on the mobile base.
        g_oe: ``4×4`` the flange in the held object's frame, as the controller assumes it.
        grasp_error: ``4×4`` the true hold's deviation from ``g_oe`` (true hold ``g_oe·grasp_error``).
        tracking: settings of ``_core.ur5_track`` (tolerances, limits, collision geometry).
    """

    g_wr: np.ndarray = field(default_factory=lambda: _pose(-0.95, 0.0, -0.75))
    g_rb: np.ndarray = field(default_factory=lambda: _pose(0.30, 0.0, 0.75))
    g_oe: np.ndarray = field(default_factory=axial_grasp)
    grasp_error: np.ndarray = field(default_factory=lambda: np.eye(4))
    tracking: dict = field(default_factory=lambda: {"table_height": 0.0, "link_radii": [0.06, 0.06, 0.05, 0.0375, 0.0375, 0.0375],
                                                    "margin": 0.005, "retime": True})

    def __post_init__(self):
        for name in ("g_wr", "g_rb", "g_oe", "grasp_error"):
            m = np.asarray(getattr(self, name), dtype=np.float64)
            if m.shape != (4, 4) or not np.isfinite(m).all() or not np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-6) \
                    or not np.allclose(m[3], [0, 0, 0, 1]):
                raise ValueError(f"Workcell.{name} must be a 4×4 rigid transform, got {m.tolist() if m.size <= 16 else m.shape}")
            object.__setattr__(self, name, m)

    @property
    def g_wb(self) -> np.ndarray:
        """``4×4`` the UR5's base in the world, ``g_wr·g_rb``."""
        return self.g_wr @ self.g_rb

    @property
    def true_grasp(self) -> np.ndarray:
        """``4×4`` the flange in the object's frame as the arm really holds it, ``g_oe·grasp_error``."""
        return self.g_oe @ self.grasp_error

    def holding(self, vertices: np.ndarray) -> "Workcell":
        """This workcell with the held object as a collider: the box bounding ``vertices`` (``V×3``,
        object frame) on the flange where the true hold ``g_oe·grasp_error`` puts it."""
        vertices = np.asarray(vertices, dtype=np.float64)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0 or not np.isfinite(vertices).all():
            raise ValueError(f"vertices must be V×3 finite points with V ≥ 1, got shape {vertices.shape}")
        lo, hi = vertices.min(0), vertices.max(0)
        centre = np.eye(4)
        centre[:3, 3] = (lo + hi) / 2
        box = np.linalg.inv(self.true_grasp) @ centre
        return dataclasses.replace(self, tracking={**self.tracking, "held_pose": box.reshape(-1).tolist(),
                                                   "held_half_extents": ((hi - lo) / 2).tolist()})

    def flange_targets(self, g_wo: np.ndarray, grasp: np.ndarray | None = None) -> np.ndarray:
        """``N×4×4`` base→flange poses ``g_wb⁻¹·g_wo·g_oe`` of object poses ``g_wo`` ``N×4×4``
        (``grasp`` instead of the assumed ``g_oe`` where given)."""
        return np.linalg.inv(self.g_wb) @ g_wo @ (self.g_oe if grasp is None else grasp)

    def object_poses(self, g_bf: np.ndarray) -> np.ndarray:
        """``N×4×4`` world poses of the held object, ``g_wb·g_bf·(g_oe·grasp_error)⁻¹``, of base→flange poses ``g_bf``."""
        return self.g_wb @ g_bf @ np.linalg.inv(self.true_grasp)
