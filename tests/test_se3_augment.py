"""The virtual camera rotation of the pose regression (:mod:`fusionservo.se3.augment`) against the
rasterizer: a frame turned by ``R`` equals the frame rendered from the turned camera."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fusionservo.data import objects as obj
from fusionservo.data.demos import camera_matrix, head_camera, base_pose
from fusionservo.se3.augment import random_rotations, rotate_views

SIZE = (96, 192)


def _view(g_wc: np.ndarray, K: np.ndarray):
    box = np.eye(4)
    box[:3, 3] = (0.0, 0.0, 0.05)
    scene = obj.tabletop([(obj.box(), box)], K, SIZE, np.zeros(6), table_mesh=obj.table())
    return scene.render_rgbd(g_wc), box


def test_a_turned_frame_is_what_the_turned_camera_renders():
    K = camera_matrix(SIZE)
    g_wc = base_pose(0.0) @ head_camera()
    (v0, box) = _view(g_wc, K)
    R = random_rotations(np.random.default_rng(3), 1, 4.0)
    turned_pose = g_wc.copy()
    turned_pose[:3, :3] = g_wc[:3, :3] @ R[0].T  # X' = R·X in camera coordinates
    v1, _ = _view(turned_pose, K)
    pose = np.linalg.inv(g_wc) @ box
    t = lambda x: torch.from_numpy(np.stack([x, x])[None])  # noqa: E731  one pair, both frames the same
    rgb, depth, mask, poses = rotate_views(t(v0.rgb), t(v0.depth), t(v0.mask == 2), t(pose), K, R)
    inside = np.isfinite(depth[0, 0].numpy()) & np.isfinite(v1.depth)
    assert inside.sum() > 0.9 * np.isfinite(v1.depth).sum()  # the table and box: only a border comes from outside

    def psnr(a: np.ndarray) -> float:
        return 10 * np.log10(255**2 / np.mean((a.astype(float)[inside] - v1.rgb.astype(float)[inside]) ** 2))

    # the textures are resampled twice (bilinearly, at low resolution): far closer than the unturned frame, not equal
    assert psnr(rgb[0, 0].numpy()) > 19 and psnr(rgb[0, 0].numpy()) > psnr(v0.rgb) + 6
    rel = np.abs(depth[0, 0].numpy()[inside] / v1.depth[inside] - 1)
    assert np.median(rel) < 5e-3 and np.mean(rel < 0.01) > 0.99  # nearest-pixel depth on the slanted table
    same = (mask[0, 0].numpy() == (v1.mask == 2))
    assert same.mean() > 0.99
    assert np.allclose(poses[0, 0].numpy(), np.linalg.inv(turned_pose) @ box, atol=1e-6)


def test_random_rotations_are_rotations_within_the_angle():
    R = random_rotations(np.random.default_rng(0), 200, 10.0)
    assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-12) and np.allclose(np.linalg.det(R), 1)
    angles = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert angles.max() <= 10.0 + 1e-9 and angles.max() > 9.0


def test_bad_shapes_are_refused():
    x = torch.zeros((1, 2, 4, 4))
    with pytest.raises(ValueError, match="rotate_views takes"):
        rotate_views(torch.zeros((1, 2, 4, 4, 3), dtype=torch.uint8), x, x.bool(), torch.zeros((1, 2, 4, 4)), np.eye(3),
                     np.eye(3)[None, None])
