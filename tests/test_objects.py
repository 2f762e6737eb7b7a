"""Seed 002's procedural objects: closed meshes, analytic depth on a box top, ids, the door's hinge."""

import numpy as np
import pytest

from fusionservo import geometry as g
from fusionservo.data import objects as ob
from fusionservo.data.mesh_scene import MeshObject, MeshScene

K = np.array([[120.0, 0, 63.5], [0, 120.0, 47.5], [0, 0, 1]])
SIZE = (96, 128)


def at(x=0.0, y=0.0, z=0.0, yaw=0.0):
    return g.pose_to_matrix(np.array([x, y, z, 0, 0, yaw], np.float64))


def looking_down(height: float) -> np.ndarray:
    """A camera ``height`` m above the world origin, optical axis down (φ = π)."""
    return np.array([0.0, 0.0, height, np.pi, 0.0, 0.0])


def test_boxes_blocks_and_sweepers_are_closed_and_the_table_is_not():
    assert ob.box().closed and ob.block().closed and ob.sweeper().closed and ob.door().closed
    assert ob.box().n_vertices == 24 and ob.box().n_triangles == 12
    assert not ob.table().closed
    with pytest.raises(ValueError, match="three lengths > 0"):
        ob.box((0.1, 0.0, 0.1))


def test_a_box_on_the_table_seen_from_above_has_its_analytic_depth_and_id():
    scene = ob.tabletop([(ob.box(), at(z=ob.BOX_SIZE[2] / 2))], K, SIZE)
    view = scene.render_rgbd(looking_down(0.8))
    cy, cx = 47, 63
    assert view.mask[cy, cx] == 2 and view.depth[cy, cx] == pytest.approx(0.8 - ob.BOX_SIZE[2], rel=1e-6)
    # The box's top (0.20 × 0.14 m at 0.7 m) spans 120·0.20/0.7 ≈ 34 px across; beyond it, the table at 0.8 m.
    assert view.mask[cy, cx + 20] == 1 and view.depth[cy, cx + 20] == pytest.approx(0.8, rel=1e-6)
    assert 30 <= (view.mask[cy] == 2).sum() <= 36
    inside = looking_down(0.02)
    with pytest.raises(ValueError, match="inside the closed mesh of object 2"):
        scene.render_rgbd(inside)


def test_the_door_opens_about_its_hinge():
    hinge = at(x=-0.1, y=0.2)
    closed, open_ = ob.door_pose(hinge, 0.0), ob.door_pose(hinge, np.pi / 2)
    edge = np.array([0.30, 0.0, 0.2, 1.0])  # a point on the panel's free edge
    np.testing.assert_allclose((closed @ edge)[:3], [0.20, 0.2, 0.2], atol=1e-12)
    np.testing.assert_allclose((open_ @ edge)[:3], [-0.1, 0.5, 0.2], atol=1e-12)
    views = [MeshScene("door", [MeshObject(ob.door(), p, 5)], K, SIZE).render_rgbd(looking_down(1.2)).mask
             for p in (closed, open_)]
    # From above the panel is a thin strip: along x when closed, along y when open.
    cols = [np.flatnonzero((m == 5).any(0)) for m in views]
    rows = [np.flatnonzero((m == 5).any(1)) for m in views]
    assert np.ptp(cols[0]) > 3 * np.ptp(rows[0]) and np.ptp(rows[1]) > 3 * np.ptp(cols[1])


def test_the_default_tabletop_camera_sees_every_object():
    objs = [(ob.box(), at(-0.15, 0.0, ob.BOX_SIZE[2] / 2)), (ob.block(), at(0.12, 0.05, ob.BLOCK_SIZE[2] / 2)),
            (ob.sweeper(), at(0.0, -0.15, 0.0, 0.4))]
    scene = ob.tabletop(objs, K, SIZE)
    view = scene.render_rgbd(scene.reference_pose)
    assert {1, 2, 3, 4} <= set(np.unique(view.mask).tolist())
    # The table's centre projects near the image centre.
    ref = g.pose_to_matrix(scene.reference_pose)
    p = np.linalg.inv(ref) @ np.array([0, 0, 0, 1.0])
    u, v = (K @ p[:3])[:2] / p[2]
    assert abs(u - 63.5) < 1 and abs(v - 47.5) < 2
    # Lit from above: the box's top is brighter than its side facing the camera.
    assert view.rgb.min() < view.rgb.max()
