"""Region-based segmentation maps (seed 001, §2.1, Algorithm 1, and Table 4's variants).

Algorithm 1, step by step, as implemented here:

1. RGB → grey ``I_g`` (``cv2.COLOR_RGB2GRAY``: 0.299 R + 0.587 G + 0.114 B, as MATLAB's ``rgb2gray``).
2. Complement ``I_c = 255 − I_g`` (the scenes are dark objects on a light background).
3. Grey opening of ``I_c`` with a disk of **radius** ``s_o`` (MATLAB ``strel('disk', s_o)``
   convention; see :func:`disk_footprint`).
4. Top-hat ``I_w = I_c − opening``, then an ``imadjust``-like stretch (:func:`adjust_intensity`).
5. Prewitt edges of ``I_w``: MATLAB ``edge(I, 'prewitt')``'s default cutoff, unthinned (:func:`prewitt_edges`).
6. Binary closing with a disk of radius ``s_c``, hole filling
   (``scipy.ndimage.binary_fill_holes``), binary erosion with a disk of radius ``s_e``.
7. 8-connected regions labelled; every region's pixels take the mean of ``I_g`` over the
   region, rounded and at least 1 so that no region is confused with the background, which is 0.
   (The paper also labels the background with its mean; the project keeps it 0 so the region
   support is simply ``map > 0``.)

Variants (seed 001, Table 4): ``"region"`` (the map above), ``"binary"`` (regions = 255),
``"dilate"`` / ``"erode"`` (the region map disturbed by grey dilation / erosion with a square
structuring element of side ``disturb_px`` ∈ 1..7, as ``cv2.dilate`` / ``cv2.erode`` with
``np.ones((k, k))``; the paper's largest is 7 px, about 3 % of a 227 px image).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy import ndimage
from skimage.morphology import disk

from .._io import rgb_to_grey
from .points import PAPER_SHORT_SIDE

#: Seed 001's structuring-element radii (§4.2.1, §4.2.3), tuned on 1280×720 images.
PAPER_RADII = {"s_o": 100, "s_c": 10, "s_e": 8}
#: Map variants of seed 001, Table 4.
VARIANTS = ("region", "binary", "dilate", "erode")
#: Largest side of the disturbing square (seed 001: "maximum size 7").
MAX_DISTURB_PX = 7

_PREWITT = np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [-1.0, -1.0, -1.0]]) / 6.0


def scaled_radius(paper_radius: int, shape: tuple[int, ...]) -> int:
    """Scale a radius tuned at 1280×720 to an image of ``shape``.

    Linear in the short side: ``max(1, round(paper_radius · min(H, W) / 720))`` with halves
    rounded up (227×227 gives s_o = 32, s_c = 3, s_e = 3).
    """
    return max(1, math.floor(paper_radius * min(shape[0], shape[1]) / PAPER_SHORT_SIDE + 0.5))


def adjust_intensity(image: np.ndarray, low_fraction: float = 0.01, high_fraction: float = 0.99) -> np.ndarray:
    """MATLAB ``imadjust(I)`` with ``stretchlim``'s default 1 %–99 % saturation on a uint8 image.

    ``low`` is the first grey level whose cumulative histogram exceeds ``low_fraction``, ``high``
    the first whose cumulative histogram reaches ``high_fraction``; ``[low, high]`` is mapped
    linearly onto ``[0, 255]`` and clipped. A flat image (``low == high``) is returned unchanged,
    as ``stretchlim`` then falls back to the full range.
    """
    cdf = np.cumsum(np.bincount(image.ravel(), minlength=256)) / image.size
    low = int(np.argmax(cdf > low_fraction))
    high = int(np.argmax(cdf >= high_fraction))
    if low >= high:
        return image.copy()
    stretched = (image.astype(np.float64) - low) * (255.0 / (high - low))
    return np.clip(np.floor(stretched + 0.5), 0, 255).astype(np.uint8)


def prewitt_edges(image: np.ndarray) -> np.ndarray:
    """Algorithm 1, step 5: Prewitt edges with MATLAB ``edge(I, 'prewitt')``'s default cutoff.

    Gradients by the Prewitt kernels / 6 (replicated border), squared magnitude ``b``, edges where
    ``b > 4·mean(b)``. MATLAB's thinning is left out on purpose: one-pixel contours break at
    gradient ties (knight's-move gaps) that a closing with a small disk cannot bridge, and hole
    filling then loses the whole object; the two-pixel band closes every step contour.
    """
    grey = image.astype(np.float64)
    gy = cv2.filter2D(grey, -1, _PREWITT, borderType=cv2.BORDER_REPLICATE)
    gx = cv2.filter2D(grey, -1, _PREWITT.T, borderType=cv2.BORDER_REPLICATE)
    b = gx * gx + gy * gy
    return b > 4.0 * b.mean()


def disk_footprint(radius: int) -> np.ndarray:
    """Digital disk ``x² + y² ≤ (radius + ½)²`` as a (2r+1)² uint8 structuring element.

    The half pixel removes the one-pixel spikes of the strict Euclidean disk (closer to MATLAB's
    octagonal ``strel('disk', r)``), which would keep a closing from bridging one-pixel gaps.
    """
    return disk(radius, strict_radius=False).astype(np.uint8)


def disk_filter(image: np.ndarray, radius: int, operation: str) -> np.ndarray:
    """Grey ``"erode"`` / ``"dilate"`` of a uint8 image by :func:`disk_footprint`, as ``cv2.erode`` / ``cv2.dilate``.

    The disk is split into its rows: one horizontal line filter per distinct half-width, then a
    min (max) over the 2r+1 row shifts — O(r) passes instead of O(r²) kernel taps, same result.
    """
    if operation not in ("erode", "dilate"):
        raise ValueError(f"unknown operation {operation!r}; expected 'erode' or 'dilate'")
    erode = operation == "erode"
    filter_line, combine, outside = (cv2.erode, np.minimum, 255) if erode else (cv2.dilate, np.maximum, 0)
    half_widths = disk_footprint(radius).sum(axis=1) // 2
    padded = cv2.copyMakeBorder(image, radius, radius, 0, 0, cv2.BORDER_CONSTANT, value=outside)
    lines = {
        w: filter_line(padded, np.ones((1, 2 * w + 1), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=outside)
        for w in set(half_widths.tolist())
    }
    result = lines[half_widths[0]][: image.shape[0]].copy()
    for dy, w in enumerate(half_widths[1:], start=1):
        combine(result, lines[w][dy : dy + image.shape[0]], out=result)
    return result


def object_mask(grey: np.ndarray, s_o: int, s_c: int, s_e: int) -> np.ndarray:
    """Algorithm 1, steps 2–6: the H×W bool mask of the objects in a uint8 grey image."""
    complement = 255 - grey
    opened = disk_filter(disk_filter(complement, s_o, "erode"), s_o, "dilate")
    top_hat = adjust_intensity(complement - opened)  # an opening never exceeds its input: no wrap-around
    edges = prewitt_edges(top_hat).astype(np.uint8)
    closed = cv2.morphologyEx(edges, cv2.MORPH_CLOSE, disk_footprint(s_c))
    filled = ndimage.binary_fill_holes(closed.astype(bool)).astype(np.uint8)
    return cv2.erode(filled, disk_footprint(s_e)).astype(bool)


def label_mean_intensity(mask: np.ndarray, grey: np.ndarray) -> np.ndarray:
    """Algorithm 1, step 7: each 8-connected region of ``mask`` ← its mean grey, background 0."""
    count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    sums = np.bincount(labels.ravel(), weights=grey.ravel(), minlength=count)
    sizes = np.bincount(labels.ravel(), minlength=count)
    means = np.clip(np.floor(sums / np.maximum(sizes, 1) + 0.5), 1, 255).astype(np.uint8)
    means[0] = 0
    return means[labels]


def disturb(region_map: np.ndarray, variant: str, disturb_px: int) -> np.ndarray:
    """Table 4's variants of a region map: ``"region"``, ``"binary"``, ``"dilate"``, ``"erode"``."""
    if variant == "binary":
        return np.where(region_map > 0, 255, 0).astype(np.uint8)
    square = np.ones((disturb_px, disturb_px), dtype=np.uint8)
    if variant == "dilate":
        return cv2.dilate(region_map, square)
    if variant == "erode":
        return cv2.erode(region_map, square)
    return region_map


def segmentation_map(
    rgb: np.ndarray,
    *,
    variant: str = "region",
    disturb_px: int = 3,
    s_o: int | None = None,
    s_c: int | None = None,
    s_e: int | None = None,
) -> np.ndarray:
    """Seed 001's segmentation map (Algorithm 1) of an H×W×3 uint8 RGB image → H×W uint8.

    ``variant`` is one of :data:`VARIANTS` (seed 001, Table 4); ``disturb_px`` (1..7) is the side
    of the square used by ``"dilate"`` / ``"erode"``. ``s_o``, ``s_c``, ``s_e`` are disk radii in
    pixels; ``None`` scales the paper's 100 / 10 / 8 to the image with :func:`scaled_radius`.
    """
    grey = rgb_to_grey(rgb)
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; expected one of {VARIANTS}")
    side = _checked_int("disturb_px", disturb_px, MAX_DISTURB_PX)
    given = {"s_o": s_o, "s_c": s_c, "s_e": s_e}
    radii = {
        name: scaled_radius(PAPER_RADII[name], grey.shape) if value is None else _checked_int(name, value)
        for name, value in given.items()
    }
    return disturb(label_mean_intensity(object_mask(grey, **radii), grey), variant, side)


def _checked_int(name: str, value: object, largest: int | None = None) -> int:
    """``value`` as an int in 1..largest (no upper bound when ``largest`` is None), else ValueError."""
    is_int = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
    if not is_int or value < 1 or (largest is not None and value > largest):
        allowed = "a positive integer" if largest is None else f"an integer in 1..{largest}"
        raise ValueError(f"{name} must be {allowed} (pixels), got {value!r}")
    return int(value)
