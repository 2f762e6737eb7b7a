"""SE(3) exponential of twist coordinates in torch, differentiable everywhere (seed 002 §III).

``exp(ξ^) = [[R, V·v], [0, 1]]`` with ``R = I + A·[ω]× + B·[ω]×²`` (Rodrigues) and
``V = I + B·[ω]× + C·[ω]×²``, ``A = sin θ/θ``, ``B = (1 − cos θ)/θ²``, ``C = (θ − sin θ)/θ³``,
``θ = ‖ω‖``; below θ = 1e-3 their Taylor series (error < 1e-13), so the gradient at ω = 0 is
finite. ``v`` is not the translation: ``t = V·v`` (``shared/CONVENTIONS.md``).
"""

from __future__ import annotations

import torch

#: Below this angle the coefficients use their Taylor series.
SMALL_ANGLE = 1e-3


def hat(w: torch.Tensor) -> torch.Tensor:
    """``[ω]×`` of ``(..., 3)`` vectors: ``(..., 3, 3)`` skew-symmetric matrices."""
    zero = torch.zeros_like(w[..., 0])
    x, y, z = w.unbind(-1)
    return torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*w.shape[:-1], 3, 3)


def _coefficients(theta2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    small = theta2 < SMALL_ANGLE**2
    t2 = torch.where(small, torch.ones_like(theta2), theta2)  # keeps the large-angle branch finite
    t = t2.sqrt()
    a = torch.where(small, 1 - theta2 / 6 + theta2**2 / 120, torch.sin(t) / t)
    b = torch.where(small, 0.5 - theta2 / 24 + theta2**2 / 720, (1 - torch.cos(t)) / t2)
    c = torch.where(small, 1 / 6 - theta2 / 120 + theta2**2 / 5040, (t - torch.sin(t)) / (t2 * t))
    return a, b, c


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """``(..., 6)`` twists ``(v, ω)`` → ``(..., 4, 4)`` rigid transforms."""
    if xi.shape[-1] != 6:
        raise ValueError(f"twists must be (..., 6) = (v, ω), got shape {tuple(xi.shape)}")
    v, w = xi[..., :3], xi[..., 3:]
    a, b, c = (k[..., None, None] for k in _coefficients((w * w).sum(-1)))
    W = hat(w)
    W2 = W @ W
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device).expand(W.shape)
    R = eye + a * W + b * W2
    t = ((eye + b * W + c * W2) @ v[..., None])[..., 0]
    bottom = torch.tensor([0, 0, 0, 1], dtype=xi.dtype, device=xi.device).expand(*xi.shape[:-1], 1, 4)
    return torch.cat([torch.cat([R, t[..., None]], -1), bottom], -2)


def inverse(g: torch.Tensor) -> torch.Tensor:
    """Inverse of ``(..., 4, 4)`` rigid transforms: ``[[Rᵀ, −Rᵀt], [0, 1]]``."""
    R, t = g[..., :3, :3], g[..., :3, 3:]
    Rt = R.transpose(-1, -2)
    return torch.cat([torch.cat([Rt, -Rt @ t], -1), g[..., 3:, :]], -2)
