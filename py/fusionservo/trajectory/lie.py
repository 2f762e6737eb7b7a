"""SE(3) adjoint and inverse left Jacobian of twist coordinates ``ξ = (v, ω)`` in numpy.

The geometry core (:mod:`fusionservo.geometry`) has ``se3_exp``/``se3_log`` but no Jacobians,
so they live here. Both functions are batched over leading dimensions and accept complex input
(no conjugation, ``θ² = ω·ω``), so :mod:`.dynamics` differentiates them by the complex step.

- ``ad_ξ = [[ω^, v^], [0, ω^]]`` (``ξ^`` acting on ``se(3)`` by the Lie bracket, ``(v, ω)`` order).
- ``J_l(ξ)`` is the left Jacobian, ``exp((ξ + δ)^) ≈ exp((J_l(ξ)·δ)^)·exp(ξ^)``, hence
  ``vee(log(exp(Δξ^)·exp(ξ^))) ≈ ξ + J_l(ξ)⁻¹·Δξ`` (``shared/CONVENTIONS.md``, seed 002 traps).
  ``J_l⁻¹ = [[J⁻¹, −J⁻¹·Q·J⁻¹], [0, J⁻¹]]`` with the SO(3) ``J⁻¹ = I − ½ω^ + (1/θ² − (1 + cos θ)/(2θ sin θ))·ω^²``
  and Barfoot's ``Q(v, ω)`` (State Estimation for Robotics, 2017, eq. 7.86); below θ = 1e-3
  the coefficients use their Taylor series (error < 1e-15).
"""

from __future__ import annotations

import numpy as np

#: Below this rotation angle the Jacobian coefficients use their Taylor series.
SMALL_ANGLE = 1e-3


def hat(w: np.ndarray) -> np.ndarray:
    """Skew matrices ``w^`` ``(..., 3, 3)`` of 3-vectors ``(..., 3)``: ``w^·x = w × x``."""
    z = np.zeros_like(w[..., 0])
    return np.stack([np.stack([z, -w[..., 2], w[..., 1]], -1),
                     np.stack([w[..., 2], z, -w[..., 0]], -1),
                     np.stack([-w[..., 1], w[..., 0], z], -1)], -2)


def ad(xi: np.ndarray) -> np.ndarray:
    """``ad_ξ = [[ω^, v^], [0, ω^]]`` ``(..., 6, 6)`` of twists ``(..., 6)``: ``ad_ξ·η = [ξ, η]``."""
    W, V = hat(xi[..., 3:]), hat(xi[..., :3])
    top = np.concatenate([W, V], -1)
    bottom = np.concatenate([np.zeros_like(W), W], -1)
    return np.concatenate([top, bottom], -2)


def _series(theta2: np.ndarray, exact, taylor: tuple[float, float]) -> np.ndarray:
    """``exact(θ)`` where θ ≥ SMALL_ANGLE, else the two-term series ``a + b·θ²``."""
    small = np.abs(theta2) < SMALL_ANGLE**2
    th = np.sqrt(np.where(small, 1.0, theta2))
    return np.where(small, taylor[0] + taylor[1] * theta2, exact(th))


def left_jacobian_inverse(xi: np.ndarray) -> np.ndarray:
    """``J_l(ξ)⁻¹`` ``(..., 6, 6)`` of twists ``ξ = (v, ω)`` ``(..., 6)`` (|ω| < 2π)."""
    v, w = xi[..., :3], xi[..., 3:]
    theta2 = np.sum(w * w, -1)
    W, V = hat(w), hat(v)
    W2 = W @ W
    eye = np.broadcast_to(np.eye(3), W.shape)
    k = _series(theta2, lambda t: 1 / t**2 - (1 + np.cos(t)) / (2 * t * np.sin(t)), (1 / 12, 1 / 720))[..., None, None]
    j_inv = eye - 0.5 * W + k * W2
    c1 = _series(theta2, lambda t: (t - np.sin(t)) / t**3, (1 / 6, -1 / 120))[..., None, None]
    c2 = _series(theta2, lambda t: (t**2 + 2 * np.cos(t) - 2) / (2 * t**4), (1 / 24, -1 / 720))[..., None, None]
    c3 = _series(theta2, lambda t: (2 * t - 3 * np.sin(t) + t * np.cos(t)) / (2 * t**5), (1 / 120, -1 / 2520))[..., None, None]
    WV, VW, WVW = W @ V, V @ W, W @ V @ W
    Q = 0.5 * V + c1 * (WV + VW + WVW) + c2 * (W2 @ V + V @ W2 - 3 * WVW) + c3 * (WVW @ W + W @ WVW)
    top = np.concatenate([j_inv, -j_inv @ Q @ j_inv], -1)
    bottom = np.concatenate([np.zeros_like(W), j_inv], -1)
    return np.concatenate([top, bottom], -2)

