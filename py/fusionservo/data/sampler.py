"""Gaussian pose perturbations around a reference camera pose (seed 000 §3, eq. 2, Algorithm 2).

A perturbation ``δ = (tx, ty, tz, rx, ry, rz)`` is drawn from ``N(0, σ²)`` per component and
applied **in the reference camera frame**: ``wTc = wTc_ref · T(δ)``, with ``T(δ)`` the pose
vector ``δ`` as a 4×4 (Euler ZYX). So ``tz`` moves along the optical axis and ``rz`` turns the
image in its plane. A draw with any ``|δ_i|`` beyond its bound is discarded and drawn again.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .. import geometry as g

_DEG = math.pi / 180


@dataclass(frozen=True)
class PoseSampler:
    """Standard deviations and bounds of the perturbation, in m and rad (seed 000 §3 defaults).

    σ_t = 0.01 m on x, y, z; σ_r = 2° on r_x, r_y and 4° on r_z; bounds ±0.1 m on x and y,
    ±0.15 m on z, ±45° on each rotation.
    """

    sigma: tuple[float, float, float, float, float, float] = (0.01, 0.01, 0.01, 2 * _DEG, 2 * _DEG, 4 * _DEG)
    bounds: tuple[float, float, float, float, float, float] = (0.1, 0.1, 0.15, 45 * _DEG, 45 * _DEG, 45 * _DEG)
    max_rejection_rounds: int = 100

    def __post_init__(self) -> None:
        for name in ("sigma", "bounds"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (6,) or not np.isfinite(v).all() or (v < 0).any():
                raise ValueError(f"sampler {name} must be 6 finite non-negative numbers (x, y, z, rx, ry, rz), got {getattr(self, name)}")
        if (np.asarray(self.bounds) <= 0).any():
            raise ValueError(f"sampler bounds must be > 0, got {self.bounds}")

    def perturbations(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` accepted perturbations ``(n, 6)`` drawn with ``rng`` (rejection sampling)."""
        if n < 0:
            raise ValueError(f"n must be ≥ 0, got {n}")
        sigma, bounds = np.asarray(self.sigma), np.asarray(self.bounds)
        out, drawn = np.empty((0, 6)), 0
        for _ in range(self.max_rejection_rounds):
            if len(out) >= n:
                return out[:n]
            # Draw enough for the remainder at the acceptance rate seen so far (capped per round).
            rate = max(len(out) / drawn, 1e-3) if drawn else 1.0
            size = int(min(max(16, 1.2 * (n - len(out)) / rate), 1_000_000))
            draws = rng.standard_normal((size, 6)) * sigma
            drawn += size
            out = np.vstack([out, draws[(np.abs(draws) <= bounds).all(axis=1)]])
        raise ValueError(
            f"the sampler bounds reject almost every draw ({len(out)} of {n} accepted after "
            f"{self.max_rejection_rounds} rounds): widen bounds {self.bounds} or shrink sigma {self.sigma}"
        )

    def sample(self, reference_pose: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` world-frame camera poses ``(n, 6)`` around ``reference_pose`` (a 6-vector)."""
        delta = g.pose_to_matrix(self.perturbations(n, rng))
        return g.matrix_to_pose(g.pose_to_matrix(reference_pose) @ delta)

    def to_dict(self) -> dict:
        """JSON-able record: σ and bounds as lists, in m and rad, in the reference camera frame."""
        d = asdict(self)
        d.update(sigma=list(self.sigma), bounds=list(self.bounds), frame="reference camera: wTc = wTc_ref · T(δ)")
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "PoseSampler":
        """Inverse of :meth:`to_dict`."""
        return cls(tuple(d["sigma"]), tuple(d["bounds"]), int(d.get("max_rejection_rounds", 100)))
