"""Seed 002's other losses: the volume loss that anchors the pose inside the object (eqs. 7–9),
the benchmark loss on sparsely known world poses (eq. 11, as ``shared/CONVENTIONS.md`` writes
it), the autoencoder's RGB reconstruction (eq. 12) and the depth reconstruction that ignores
missing depth (eq. 13)."""

from __future__ import annotations

import torch

from .lie import se3_log
from .warp import backproject


def volume_box(depth: torch.Tensor, mask: torch.Tensor, K: torch.Tensor, margin: float = 0.02) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 7: per frame, the box ``(B, 3)`` min and max corners around the camera-frame point cloud
    of the mask's pixels with known depth, widened by ``margin`` metres. A frame with no such
    pixel is an error (there is nothing to anchor its pose to)."""
    known = mask & torch.isfinite(depth)
    empty = ~known.flatten(1).any(1)
    if empty.any():
        raise ValueError(f"frames {empty.nonzero().flatten().tolist()} have no mask pixel with known depth; "
                         "the volume loss needs the object's point cloud")
    X = backproject(torch.where(known, depth, torch.zeros_like(depth)), K)
    inf = torch.tensor(float("inf"), dtype=X.dtype)
    lo = torch.where(known[..., None], X, inf).flatten(1, 2).amin(1) - margin
    hi = torch.where(known[..., None], X, -inf).flatten(1, 2).amax(1) + margin
    return lo, hi


def volume_loss(t: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """Eqs. 8–9: the mean over frames of ``Σ_ζ f(ζ)``, ``f`` zero inside ``[lo, hi)`` and the squared
    distance to the box outside, for the translations ``t`` ``(B, 3)`` of the predicted poses."""
    return ((lo - t).clamp(min=0) ** 2 + (t - hi).clamp(min=0) ** 2).sum(-1).mean()


def autoencoder_loss(rgb: torch.Tensor, rgb_hat: torch.Tensor) -> torch.Tensor:
    """Eq. 12 as a mean: the squared RGB reconstruction error."""
    return ((rgb - rgb_hat) ** 2).mean()


def depth_loss(depth: torch.Tensor, depth_hat: torch.Tensor) -> torch.Tensor:
    """Eq. 13 as a mean over the pixels with known depth: missing (NaN) pixels take no part, and
    their gradient is zero, not NaN."""
    known = torch.isfinite(depth)
    err = torch.where(known, depth, depth_hat.detach()) - depth_hat
    return torch.where(known, err**2, torch.zeros_like(err)).sum() / known.sum().clamp(min=1)


def bench_loss(g_wc: torch.Tensor, g_c: torch.Tensor, xi_w: torch.Tensor) -> torch.Tensor:
    """Eq. 11 composed, then logged: the mean of ``‖vee(log(g_wc·ĝ^c)) − ξ̄^w‖²`` over the frames
    whose world twist ``ξ̄^w`` ``(B, 6)`` is known, ``g_wc = g_wr·g_rc`` ``(B, 4, 4)`` (eq. 10),
    ``ĝ^c = exp(ξ̂^c)`` ``(B, 4, 4)`` the predicted poses."""
    return ((se3_log(g_wc.to(g_c.dtype) @ g_c) - xi_w.to(g_c.dtype)) ** 2).sum(-1).mean()
