"""SE(3) exponential and logarithm of twist coordinates in torch (seed 002 §III, eq. 11).

``exp(ξ^) = [[R, V·v], [0, 1]]`` with ``R = I + A·[ω]× + B·[ω]×²`` (Rodrigues) and
``V = I + B·[ω]× + C·[ω]×²``, ``A = sin θ/θ``, ``B = (1 − cos θ)/θ²``, ``C = (θ − sin θ)/θ³``,
``θ = ‖ω‖``; below θ = 1e-3 their Taylor series (error < 1e-13), so the gradient at ω = 0 is
finite. ``v`` is not the translation: ``t = V·v`` (``shared/CONVENTIONS.md``). The logarithm
takes ``θ = atan2(‖s‖, (tr R − 1)/2)`` with ``s = vee(R − Rᵀ)/2 = sin θ·n`` (well conditioned
where ``acos`` is not), the axis from the symmetric part of ``R`` within 10⁻² of π, and ``v = V⁻¹·t`` with
``V⁻¹ = I − ½[ω]× + (1 − A/(2B))/θ²·[ω]×²``.
"""

from __future__ import annotations

import torch

#: Below this angle the coefficients use their Taylor series.
SMALL_ANGLE = 1e-3
#: Within this of π the logarithm takes the rotation axis from the symmetric part of ``R``.
NEAR_PI = 1e-2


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


def vee(W: torch.Tensor) -> torch.Tensor:
    """``(..., 3)`` vectors of ``(..., 3, 3)`` skew-symmetric matrices (the inverse of :func:`hat`)."""
    return torch.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], -1)


def so3_log(R: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotations → rotation vectors ``θ·n`` ``(..., 3)``, θ ∈ [0, π]."""
    s = vee(R - R.transpose(-1, -2)) / 2
    c = (R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    sin = s.norm(dim=-1)
    theta = torch.atan2(sin, c)
    small = theta < SMALL_ANGLE
    factor = torch.where(small, 1 + theta**2 / 6, theta / torch.where(small, torch.ones_like(sin), sin))
    w = s * factor[..., None]
    near_pi = theta > torch.pi - NEAR_PI
    # Both branches always (no data-dependent `if`): an exported graph then has the one near π too.
    # (R + Rᵀ)/2 = cos θ·I + (1 − cos θ)·n·nᵀ: its column of the largest diagonal is along n.
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    B = ((R + R.transpose(-1, -2)) / 2 - c[..., None, None] * eye) / (1 - c)[..., None, None].clamp(min=1e-12)
    k = B.diagonal(dim1=-2, dim2=-1).argmax(-1)
    col = torch.gather(B, -1, k[..., None, None].expand(*B.shape[:-1], 1))[..., 0]
    n = col / col.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    n = torch.where(((n * s).sum(-1) < 0)[..., None], -n, n)  # the side s points to (sin θ > 0)
    return torch.where(near_pi[..., None], theta[..., None] * n, w)


def rotation_6d(a: torch.Tensor) -> torch.Tensor:
    """``(..., 6)`` → ``(..., 3, 3)`` rotations: the two 3-vectors ``a₁, a₂`` Gram–Schmidt
    orthonormalized into the first two columns, the third their cross product (Zhou et al., "On
    the continuity of rotation representations in neural networks", CVPR 2019, §4.2). Unlike a
    rotation vector, it is continuous over all of SO(3): a network can follow a full turn."""
    if a.shape[-1] != 6:
        raise ValueError(f"the 6-D rotation representation is (..., 6), got shape {tuple(a.shape)}")
    b1 = torch.nn.functional.normalize(a[..., :3], dim=-1)
    a2 = a[..., 3:]
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
    return torch.stack([b1, b2, torch.linalg.cross(b1, b2)], -1)


def se3_log(g: torch.Tensor) -> torch.Tensor:
    """``(..., 4, 4)`` rigid transforms → twists ``(v, ω)`` ``(..., 6)`` with ``exp`` of them = ``g``."""
    return twist_of(g[..., :3, 3], so3_log(g[..., :3, :3]))


def twist_of(t: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Twists ``(v, ω)`` ``(..., 6)`` of the transforms with translation ``t`` and rotation vector
    ``w`` (``‖w‖ < 2π``): ``v = V(ω)⁻¹·t`` (the closed form :func:`se3_log` uses), so
    ``se3_exp`` of them is ``[exp([w]×) | t]``."""
    theta2 = (w * w).sum(-1)
    a, b, _ = _coefficients(theta2)
    small = theta2 < SMALL_ANGLE**2
    # (1 − A/(2B))/θ², which tends to 1/12.
    k = torch.where(small, 1 / 12 + theta2 / 720, (1 - a / (2 * b)) / torch.where(small, torch.ones_like(theta2), theta2))
    W = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(W.shape)
    v = ((eye - W / 2 + k[..., None, None] * (W @ W)) @ t[..., None])[..., 0]
    return torch.cat([v, w], -1)
