"""Ordered image pairs of a dataset and their train/val/test splits (seed 000 §4.1).

Pair ``(i, j)`` with ``i ≠ j`` means *desired* = image i, *current* = image j: the triplet
``[I_desired, I_current, v]`` of seed 000, with ``v`` the label law from pose j to pose i.
``n`` images give ``n(n−1)`` ordered pairs (359,400 for 600).

Split modes:

- ``"pair"`` (the paper): all pairs shuffled and cut 70/15/15, so every image appears in every
  split;
- ``"image"``: the images are shuffled and cut 70/15/15 first, and a split holds the pairs of its
  own images only — no test image is ever seen in training.
"""

from __future__ import annotations

import numpy as np

SPLITS = ("train", "val", "test")
SPLIT_MODES = ("pair", "image")
FRACTIONS = (0.70, 0.15, 0.15)


def all_pairs(images: np.ndarray) -> np.ndarray:
    """Every ordered pair ``(i, j)``, ``i ≠ j``, of the image indices ``images``, as ``(M, 2)`` int32."""
    images = np.asarray(images, np.int32)
    i, j = np.meshgrid(images, images, indexing="ij")
    keep = i != j
    return np.column_stack([i[keep], j[keep]]).astype(np.int32)


def _cut(m: int) -> tuple[int, int]:
    n_train = int(round(FRACTIONS[0] * m))
    n_val = int(round(FRACTIONS[1] * m))
    return n_train, n_train + n_val


def split_pairs(n_images: int, mode: str, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The pairs of each split, ``{"train": (M_tr, 2), "val": …, "test": …}``, shuffled by ``rng``."""
    if mode not in SPLIT_MODES:
        raise ValueError(f"split must be one of {SPLIT_MODES}, got {mode!r}")
    if n_images < 2:
        raise ValueError(f"need at least 2 images to form pairs, got {n_images}")
    if mode == "pair":
        pairs = all_pairs(np.arange(n_images))
        pairs = pairs[rng.permutation(len(pairs))]
        a, b = _cut(len(pairs))
        return dict(zip(SPLITS, (pairs[:a], pairs[a:b], pairs[b:])))
    if n_images < 6:
        raise ValueError(f"an image-disjoint split needs at least 6 images (2 per split), got {n_images}")
    images = rng.permutation(n_images)
    a, b = _cut(n_images)
    a, b = max(a, 2), min(max(b, a + 2), n_images - 2)
    groups = (images[:a], images[a:b], images[b:])
    return {name: (p := all_pairs(np.sort(grp)))[rng.permutation(len(p))] for name, grp in zip(SPLITS, groups)}
