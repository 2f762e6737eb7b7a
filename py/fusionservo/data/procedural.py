"""Procedural textures for training scenes: as many photographs as a policy needs to learn geometry
rather than one picture's texture (issue 11, generalization to a scene it never saw).

``dead_leaves(seed)`` is the dead-leaves model (Matheron 1968; Lee, Mumford & Huang 2001): opaque
discs of random colour dropped one over the other, radii drawn from a power law ``p(r) ∝ r⁻³``
between ``r_min`` and ``r_max``, which gives the scale invariance and the occlusion edges of
natural images. Scene spec ``dead-leaves:SEED`` (:func:`fusionservo.data.scene.load_image`).
"""

from __future__ import annotations

import numpy as np

#: Scene spec prefix of a dead-leaves texture: ``dead-leaves:SEED`` (SEED an integer ≥ 0).
DEAD_LEAVES = "dead-leaves:"


def dead_leaves(seed: int, size: int = 512, r_min: float = 3.0, r_max: float = 120.0, discs: int = 10000) -> np.ndarray:
    """A ``size×size×3`` uint8 dead-leaves texture, a function of ``seed`` alone."""
    import cv2

    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer ≥ 0, got {seed!r}")
    if not (0 < r_min < r_max) or size < 8 or discs < 1:
        raise ValueError(f"need 0 < r_min < r_max, size ≥ 8 and discs ≥ 1, got r_min={r_min}, r_max={r_max}, "
                         f"size={size}, discs={discs}")
    rng = np.random.default_rng([seed, 7])
    radii = disc_radii(rng, discs, r_min, r_max)
    centres = rng.uniform(-r_max, size + r_max, (discs, 2))
    colours = rng.integers(0, 256, (discs, 3))
    image = np.full((size, size, 3), rng.integers(0, 256, 3), np.uint8)
    for (x, y), r, c in zip(centres, radii, colours):
        cv2.circle(image, (int(x), int(y)), max(1, int(round(r))), tuple(int(v) for v in c), -1, cv2.LINE_AA)
    return image


def disc_radii(rng: np.random.Generator, n: int, r_min: float, r_max: float) -> np.ndarray:
    """``n`` radii with density ``p(r) ∝ r⁻³`` on ``[r_min, r_max]`` (by the inverse of its CDF
    ``F(r) = (r_min⁻² − r⁻²) / (r_min⁻² − r_max⁻²)``)."""
    u = rng.random(n)
    return (r_min ** -2 - u * (r_min ** -2 - r_max ** -2)) ** -0.5


def parse_dead_leaves(spec: str) -> int:
    """The seed of a ``dead-leaves:SEED`` spec, or a ``ValueError`` saying what was expected."""
    text = spec[len(DEAD_LEAVES):]
    if not text.isdigit():
        raise ValueError(f"scene {spec!r}: expected {DEAD_LEAVES}SEED with SEED an integer ≥ 0")
    return int(text)
