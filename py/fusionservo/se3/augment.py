"""Virtual camera rotations of RGB-D frames with their pose targets: a label-free augmentation of
the pose regression (``init="motion"``'s start) that shows the network the object elsewhere in the
image with the pose that goes with it.

A camera turned by ``R`` about its centre sees the point ``X`` at ``X' = R·X``: the image moves by
the homography ``H = K·R·K⁻¹`` (exact, whatever the scene's depth), a pixel's depth becomes
``z' = (R·X)_z = z·(R·K⁻¹·ũ)_z`` with ``ũ`` its source pixel, and the object's pose in the
camera becomes ``g' = [R 0; 0 1]·g``. Nothing here needs a label: ``g`` is the regression's target
(the accumulated pair motions). Pixels that come from outside the frame are black, of unknown
depth (NaN) and not the object.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from .. import geometry as g


def random_rotations(rng: np.random.Generator, n: int, max_deg: float) -> np.ndarray:
    """``n×3×3`` rotations about axes uniform on the sphere by angles uniform in ``[0, max_deg]``."""
    axes = rng.standard_normal((n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return g.so3_exp(axes * np.radians(rng.uniform(0.0, max_deg, n))[:, None])


def rotate_views(rgb: torch.Tensor, depth: torch.Tensor, mask: torch.Tensor, poses: torch.Tensor, K: np.ndarray,
                 R: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The frames of a batch of pairs as a camera turned by ``R`` (``B×3×3``, one per pair) sees them.

    Args:
        rgb: ``(B, 2, H, W, 3)`` uint8; depth: ``(B, 2, H, W)`` metres (NaN unknown); mask:
            ``(B, 2, H, W)`` bool; poses: ``(B, 2, 4, 4)`` the object in the camera; K: ``3×3``.

    Returns:
        ``(rgb, depth, mask, poses)`` of the same shapes and dtypes (RGB bilinear, depth and mask nearest).
    """
    b, two, h, w = depth.shape
    if rgb.shape != (b, two, h, w, 3) or mask.shape != depth.shape or poses.shape != (b, two, 4, 4) or R.shape != (b, 3, 3):
        raise ValueError(f"rotate_views takes rgb (B, 2, H, W, 3), depth and mask (B, 2, H, W), poses (B, 2, 4, 4) and R (B, 3, 3); "
                         f"got {tuple(rgb.shape)}, {tuple(depth.shape)}, {tuple(mask.shape)}, {tuple(poses.shape)}, {R.shape}")
    K_inv = np.linalg.inv(K)
    # Each output pixel u' looks up its source u = K·Rᵀ·K⁻¹·u' (the inverse homography).
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    out_px = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3)
    src = np.einsum("ij,bjk,kl,nl->bni", K, np.swapaxes(R, 1, 2), K_inv, out_px)
    src = src[..., :2] / src[..., 2:3]
    # depth scale of the source pixel's ray in the turned camera: (R·K⁻¹·ũ)_z
    scale = np.einsum("bj,jk,bnk->bn", R[:, 2], K_inv, np.concatenate([src, np.ones_like(src[..., :1])], -1))
    grid = torch.from_numpy(np.stack([2 * (src[..., 0] + 0.5) / w - 1, 2 * (src[..., 1] + 0.5) / h - 1], -1)
                            .reshape(b, h, w, 2)).float()
    grid2 = grid.repeat_interleave(two, 0)
    inside = ((grid2.abs() <= 1).all(-1)).reshape(b, two, h, w)
    flat = lambda x: x.reshape(b * two, *x.shape[2:])  # noqa: E731
    img = F.grid_sample(flat(rgb).permute(0, 3, 1, 2).float(), grid2, mode="bilinear", padding_mode="zeros", align_corners=False)
    new_rgb = img.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).reshape(rgb.shape)
    d = F.grid_sample(torch.nan_to_num(flat(depth).float(), nan=-1.0)[:, None], grid2, mode="nearest", padding_mode="zeros",
                      align_corners=False)[:, 0].reshape(depth.shape)
    z = torch.from_numpy(scale.reshape(b, 1, h, w)).float() * d
    new_depth = torch.where(inside & (d > 0), z, torch.tensor(math.nan)).to(depth.dtype)
    m = F.grid_sample(flat(mask).float()[:, None], grid2, mode="nearest", padding_mode="zeros", align_corners=False)[:, 0]
    new_mask = (m.reshape(mask.shape) > 0.5) & inside
    turn = torch.eye(4, dtype=poses.dtype).repeat(b, 1, 1)
    turn[:, :3, :3] = torch.from_numpy(R).to(poses.dtype)
    return new_rgb, new_depth, new_mask, turn[:, None] @ poses
