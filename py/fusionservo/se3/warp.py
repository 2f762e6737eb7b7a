"""The rigid-motion warp of an object's pixels from frame t to frame t+1 (seed 002 eqs. 2–6).

With ``g_t = cTo`` at time t, a point fixed on the object moves in camera coordinates by
``X' = g_{t+1}·g_t⁻¹·X`` — the corrected eq. 3 (the printed ``g_{o_t o_{t+1}}⁻¹·X`` is off by
about a metre; ``shared/CONVENTIONS.md``). Eq. 2 is the back-projection ``X = d·K⁻¹(u, v, 1)``
and eq. 4 the projection ``u' = fx·X'/Z' + cx``, ``v' = fy·Y'/Z' + cy``, both with the
project's pixel-unit ``K``. Frame t+1 is sampled at ``(u', v')`` bilinearly
(``torch.nn.functional.grid_sample``, pixel centres at integers), so every loss is
differentiable in the poses and in the depth.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .lie import inverse


def pixel_grid(h: int, w: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """``(h, w, 3)`` homogeneous pixel coordinates ``(u, v, 1)``."""
    v, u = torch.meshgrid(torch.arange(h, dtype=dtype, device=device), torch.arange(w, dtype=dtype, device=device), indexing="ij")
    return torch.stack([u, v, torch.ones_like(u)], -1)


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Eq. 2: ``(B, H, W)`` depths → ``(B, H, W, 3)`` camera-frame points ``d·K⁻¹(u, v, 1)``."""
    _, h, w = depth.shape
    rays = pixel_grid(h, w, depth.dtype, depth.device) @ torch.linalg.inv(K).T.to(depth.dtype)
    return depth[..., None] * rays


def project(X: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 4: ``(..., 3)`` points → pixels ``(..., 2)`` and their depths ``Z'`` ``(...)``."""
    K = K.to(X.dtype)
    z = X[..., 2]
    safe = torch.where(z.abs() > 1e-9, z, torch.full_like(z, 1e-9))
    u = K[0, 0] * X[..., 0] / safe + K[0, 1] * X[..., 1] / safe + K[0, 2]
    v = K[1, 1] * X[..., 1] / safe + K[1, 2]
    return torch.stack([u, v], -1), z


def moved_points(X: torch.Tensor, g_t: torch.Tensor, g_t1: torch.Tensor) -> torch.Tensor:
    """The corrected eq. 3: ``(B, H, W, 3)`` points of the object at t where it is at t+1,
    ``g_{t+1}·g_t⁻¹·X``, with ``g`` the ``(B, 4, 4)`` poses ``cTo``."""
    M = g_t1 @ inverse(g_t)
    return torch.einsum("bij,bhwj->bhwi", M[:, :3, :3], X) + M[:, None, None, :3, 3]


def sample(image: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """``(B, C, H, W)`` sampled bilinearly at pixel coordinates ``uv`` ``(B, H', W', 2)`` (zeros
    outside the image)."""
    h, w = image.shape[-2:]
    grid = torch.stack([2 * uv[..., 0] / (w - 1) - 1, 2 * uv[..., 1] / (h - 1) - 1], -1)
    return F.grid_sample(image, grid.to(image.dtype), mode="bilinear", padding_mode="zeros", align_corners=True)


def warp_losses(rgb_t: torch.Tensor, depth_t: torch.Tensor, mask_t: torch.Tensor, rgb_t1: torch.Tensor,
                depth_t1: torch.Tensor, g_t: torch.Tensor, g_t1: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Eqs. 5 and 6, forward (t → t+1): the photometric loss ``|I_t(u, v) − I_{t+1}(u', v')|₁`` and
    the depth-consistency loss ``|d_t + W − d_{t+1}(u', v')|`` with ``W = Z' − Z``, each the mean
    over the mask's pixels whose depth is known and whose ``(u', v')`` falls where frame t+1's
    depth is known (eq. 5 sums; the mean keeps the scale of the loss independent of the
    object's size in the image). ``rgb``: ``(B, 3, H, W)``; ``depth``: ``(B, H, W)`` metres (NaN
    unknown); ``mask_t``: ``(B, H, W)`` bool; ``g``: ``(B, 4, 4)`` ``cTo``."""
    known_t = mask_t & torch.isfinite(depth_t)
    d_t = torch.where(known_t, depth_t, torch.zeros_like(depth_t))
    X1 = moved_points(backproject(d_t, K), g_t, g_t1)
    uv, z1 = project(X1, K)
    known_t1 = torch.isfinite(depth_t1)
    d_t1 = torch.where(known_t1, depth_t1, torch.zeros_like(depth_t1))
    # A sample is trusted where all four texels it mixes had depth: the sampled indicator is 1.
    trusted = sample(known_t1[:, None].to(d_t1.dtype), uv)[:, 0] > 1 - 1e-6
    valid = known_t & trusted & (z1 > 0)
    n = valid.sum().clamp(min=1)
    photo = (rgb_t - sample(rgb_t1, uv)).abs().sum(1)
    consis = (z1 - sample(d_t1[:, None], uv)[:, 0]).abs()  # eq. 6's d_t + W is Z' (d_t = Z, W = Z' − Z)
    return torch.where(valid, photo, 0).sum() / n, torch.where(valid, consis, 0).sum() / n


def pair_losses(rgb: tuple, depth: tuple, mask: tuple, g: tuple, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward plus backward (t+1 → t, with ``g_t·g_{t+1}⁻¹``) photometric and depth losses of a
    pair of frames, each argument a ``(t, t+1)`` tuple as in :func:`warp_losses`."""
    forward = warp_losses(rgb[0], depth[0], mask[0], rgb[1], depth[1], g[0], g[1], K)
    backward = warp_losses(rgb[1], depth[1], mask[1], rgb[0], depth[0], g[1], g[0], K)
    return forward[0] + backward[0], forward[1] + backward[1]
