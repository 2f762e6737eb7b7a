"""Procedural objects on a textured table for seed 002's tasks (flipping a box, sweeping with a
sweeper, stacking and moving blocks, opening a door; seed 002 §VII, Table II), as meshes for
:class:`~fusionservo.data.mesh_scene.MeshScene`.

World frame: z up, the table top is the plane z = 0. Every object's mesh is in its own frame;
its pose ``wTo`` places it. Textures are dead-leaves images (:mod:`.procedural`), so every face
carries trackable texture (seed 002's optical-flow losses need it), one seed per object.

- ``box(size)``: a cuboid of ``size = (x, y, z)`` metres, origin at its centre, each face
  textured with the whole texture (24 vertices; the seams weld, so it is a closed mesh);
- ``block``: a small box (``BLOCK_SIZE``);
- ``door(width, height, thickness)``: a panel whose frame origin is on its hinge axis (the
  panel's left edge, bottom), so ``door_pose(hinge_pose, angle)`` opens it about z;
- ``sweeper``: a head (flat box) and a handle (long thin box) rising from it at 60°, one mesh of
  two closed parts, origin at the head's centre on the floor;
- ``table(side)``: a square top of side ``side`` centred on the world origin (an open mesh).
"""

from __future__ import annotations

import math

import numpy as np

from .. import _core
from .. import geometry as g
from .mesh_scene import MeshObject, MeshScene
from .procedural import dead_leaves

BLOCK_SIZE = (0.05, 0.05, 0.05)
BOX_SIZE = (0.20, 0.14, 0.10)
TEXTURE_SIDE = 128
#: The light of :func:`tabletop` scenes: from above and behind the default camera, 40 % ambient.
LIGHT_DIRECTION, AMBIENT = (0.3, -0.4, 0.866), 0.4
#: Faces of an axis-aligned unit cube: (normal axis, sign) and its four corners counter-clockwise
#: seen from outside, as (±1, ±1, ±1) multipliers of the half-sizes.
_FACES = [
    ((-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)),  # +z
    ((-1, 1, -1), (1, 1, -1), (1, -1, -1), (-1, -1, -1)),  # −z
    ((1, -1, -1), (1, 1, -1), (1, 1, 1), (1, -1, 1)),  # +x
    ((-1, 1, -1), (-1, -1, -1), (-1, -1, 1), (-1, 1, 1)),  # −x
    ((1, 1, -1), (-1, 1, -1), (-1, 1, 1), (1, 1, 1)),  # +y
    ((-1, -1, -1), (1, -1, -1), (1, -1, 1), (-1, -1, 1)),  # −y
]


def _texture(seed: int) -> np.ndarray:
    return dead_leaves(seed, TEXTURE_SIDE, r_min=2.0, r_max=30.0, discs=1500)


def _cuboid_parts(size, centre=(0.0, 0.0, 0.0), tilt: np.ndarray | None = None):
    """(positions 24×3, texcoords 24×2, triangles 12×3) of a cuboid, optionally rotated by ``tilt``
    (3×3) about its centre, then moved to ``centre``."""
    half = np.asarray(size, np.float64) / 2
    if half.shape != (3,) or not (half > 0).all():
        raise ValueError(f"size must be three lengths > 0 m, got {list(np.asarray(size).ravel())}")
    corners = np.array([c for face in _FACES for c in face], np.float64) * half
    if tilt is not None:
        corners = corners @ np.asarray(tilt).T
    corners += np.asarray(centre, np.float64)
    side = TEXTURE_SIDE - 1
    texcoords = np.tile(np.array([[0, side], [side, side], [side, 0], [0, 0]], np.float64), (6, 1))
    quads = np.arange(24).reshape(6, 4)
    triangles = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]).astype(np.uint32)
    return corners, texcoords, triangles


def _mesh(parts: list, seed: int) -> "_core.Mesh":
    positions, texcoords, triangles, offset = [], [], [], 0
    for p, t, tri in parts:
        positions.append(p)
        texcoords.append(t)
        triangles.append(tri + offset)
        offset += len(p)
    return _core.Mesh(np.ascontiguousarray(np.concatenate(positions)), np.ascontiguousarray(np.concatenate(texcoords)),
                      np.ascontiguousarray(np.concatenate(triangles), np.uint32), _texture(seed))


def box(size=BOX_SIZE, seed: int = 1) -> "_core.Mesh":
    """A closed textured cuboid of ``size`` metres centred on its origin."""
    return _mesh([_cuboid_parts(size)], seed)


def block(seed: int = 2) -> "_core.Mesh":
    """A small closed textured cube (``BLOCK_SIZE``)."""
    return box(BLOCK_SIZE, seed)


def door(width: float = 0.30, height: float = 0.45, thickness: float = 0.02, seed: int = 3) -> "_core.Mesh":
    """A door panel with its origin on the hinge axis: the panel spans x ∈ [0, width],
    y ∈ [−thickness/2, thickness/2], z ∈ [0, height]."""
    return _mesh([_cuboid_parts((width, thickness, height), (width / 2, 0.0, height / 2))], seed)


def door_pose(hinge_pose: np.ndarray, angle: float) -> np.ndarray:
    """``wTo`` of a door whose hinge (its frame, z the axis) is at ``hinge_pose`` (4×4), opened by
    ``angle`` radians about the hinge axis."""
    return np.asarray(hinge_pose, np.float64) @ g.pose_to_matrix(np.array([0, 0, 0, 0, 0, angle], np.float64))


def sweeper(seed: int = 4) -> "_core.Mesh":
    """A sweeper: a 0.25 × 0.06 × 0.03 m head on the floor and a 0.6 m handle (2 cm square)
    rising from the head's centre at 60° from the floor, along +x."""
    head = _cuboid_parts((0.06, 0.25, 0.03), (0.0, 0.0, 0.015))
    tilt = math.radians(30.0)  # the handle's axis leans 30° from vertical towards +x
    r = g.pose_to_matrix(np.array([0, 0, 0, 0, tilt, 0], np.float64))[:3, :3]
    centre = np.array([0.0, 0.0, 0.03]) + r @ np.array([0.0, 0.0, 0.3])
    handle = _cuboid_parts((0.02, 0.02, 0.6), centre, r)
    return _mesh([head, handle], seed)


def table(side: float = 1.2, seed: int = 0) -> "_core.Mesh":
    """A square textured table top of ``side`` metres at z = 0, centred on the origin."""
    h = side / 2
    corners = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], np.float64)
    big = dead_leaves(seed, 512)
    s = 511.0
    texcoords = np.array([[0, s], [s, s], [s, 0], [0, 0]], np.float64)
    return _core.Mesh(corners, texcoords, np.array([[0, 1, 2], [0, 2, 3]], np.uint32), big)


def tabletop(objects: list[tuple["_core.Mesh", np.ndarray]], K: np.ndarray, size: tuple[int, int],
             reference_pose=(0.0, -0.6, 0.5, -2.2655, 0.0, 0.0), table_side: float = 1.2, light_direction=LIGHT_DIRECTION,
             ambient: float = AMBIENT, table_mesh: "_core.Mesh | None" = None) -> MeshScene:
    """The table (id 1) and ``objects`` as ``(mesh, wTo)`` (ids 2, 3, …), lit from above; the
    default reference camera looks at the table centre from 0.6 m away and 0.5 m up.
    ``table_mesh``: a :func:`table` built once, for many scenes (a video's frames)."""
    table_obj = MeshObject(table(table_side) if table_mesh is None else table_mesh, np.eye(4), 1)
    posed = [MeshObject(m, np.asarray(p, np.float64), i + 2) for i, (m, p) in enumerate(objects)]
    d = np.asarray(light_direction, np.float64)
    return MeshScene("tabletop", [table_obj, *posed], K, size, reference_pose, fill=(40, 40, 40),
                     light_direction=d / np.linalg.norm(d), ambient=ambient)
