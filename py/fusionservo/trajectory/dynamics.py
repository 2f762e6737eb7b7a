"""Process models of the hidden state ``x_t = [ξ_t; Δξ_t]`` (12-D) of trajectory learning.

Both are nonlinear in the state; the smoother (:mod:`.kalman`) uses them through
:meth:`Dynamics.linearize`, the first-order expansion ``f(x) ≈ f(x̄) + F·(x − x̄)`` about a
reference trajectory ``x̄`` (the extended Kalman smoother). ``Δξ_{t+1} = Δξ_t`` in both.

- ``"composition"`` (default, ``shared/CONVENTIONS.md``): seed 002's stated motion
  ``g_{ξ_{t+1}} = g_{Δξ}·g_{ξ_t}`` to first order in ``Δξ``, ``ξ_{t+1} = ξ_t + J_l(ξ_t)⁻¹·Δξ_t``.
  ``∂(J_l(ξ)⁻¹·Δξ)/∂ξ`` has no short closed form; it is taken by the complex step
  (Squire & Trapp 1998), exact to rounding, batched over ``t``.
- ``"eq16"``: seed 002 eq. 16 as printed, ``ξ_{t+1} = ξ_t + A·Δξ_t`` with eq. 15's
  ``A = [[−ω̂_t, −v̂_t], [0, −ω̂_t]] = −ad_{ξ_t}``; the adjoint's linearization, not the
  composition (CONVENTIONS). ``∂(−ad_ξ·Δξ)/∂ξ = ∂(ad_{Δξ}·ξ)/∂ξ = ad_{Δξ}``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .lie import ad, left_jacobian_inverse

#: The complex step ``h`` of the composition model's Jacobian: ``∂f/∂x_i = Im f(x + i·h·e_i)/h``.
COMPLEX_STEP = 1e-20


def _composition_increment(xi: np.ndarray, dxi: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", left_jacobian_inverse(xi), dxi)


def _eq16_increment(xi: np.ndarray, dxi: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", -ad(xi), dxi)


def _composition_jacobian(xi: np.ndarray, dxi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    steps = 1j * COMPLEX_STEP * np.eye(6)
    perturbed = _composition_increment(xi[..., None, :] + steps, dxi[..., None, :])  # (..., 6 inputs, 6 outputs)
    d_xi = np.swapaxes(perturbed.imag / COMPLEX_STEP, -1, -2)
    return d_xi, left_jacobian_inverse(xi)


def _eq16_jacobian(xi: np.ndarray, dxi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return ad(dxi), -ad(xi)


@dataclass(frozen=True)
class Dynamics:
    """A process model ``ξ_{t+1} = ξ_t + g(ξ_t, Δξ_t)``, ``Δξ_{t+1} = Δξ_t``.

    ``increment(ξ, Δξ) -> g`` ``(..., 6)``; ``partials(ξ, Δξ) -> (∂g/∂ξ, ∂g/∂Δξ)``, each ``(..., 6, 6)``.
    """

    name: str
    increment: Callable[[np.ndarray, np.ndarray], np.ndarray]
    partials: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]

    def step(self, x: np.ndarray) -> np.ndarray:
        """``f(x)`` ``(..., 12)`` of states ``x = [ξ; Δξ]`` ``(..., 12)``."""
        xi, dxi = x[..., :6], x[..., 6:]
        return np.concatenate([xi + self.increment(xi, dxi), dxi], -1)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """``F = ∂f/∂x`` ``(..., 12, 12)`` at states ``x`` ``(..., 12)``."""
        d_xi, d_dxi = self.partials(x[..., :6], x[..., 6:])
        eye = np.broadcast_to(np.eye(6), d_xi.shape)
        top = np.concatenate([eye + d_xi, d_dxi], -1)
        bottom = np.concatenate([np.zeros_like(d_xi), eye], -1)
        return np.concatenate([top, bottom], -2)

    def linearize(self, x_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(F_t, b_t)`` with ``f(x) ≈ F_t·x + b_t`` near ``x_ref[t]`` ``(T, 12)``; ``b_t = f(x̄_t) − F_t·x̄_t``."""
        F = self.jacobian(x_ref).real
        b = self.step(x_ref) - np.einsum("tij,tj->ti", F, x_ref)
        return F, b


DYNAMICS = {
    "composition": Dynamics("composition", _composition_increment, _composition_jacobian),
    "eq16": Dynamics("eq16", _eq16_increment, _eq16_jacobian),
}


def dynamics(name: str) -> Dynamics:
    """The process model called ``name`` (``"composition"`` or ``"eq16"``)."""
    try:
        return DYNAMICS[name]
    except KeyError:
        raise ValueError(f"dynamics must be one of {sorted(DYNAMICS)}, got {name!r}") from None
