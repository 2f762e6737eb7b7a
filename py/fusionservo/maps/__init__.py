"""Early-fusion maps: extra H×W channels stacked with the RGB images at the CNN's input.

Map kinds:

- ``seg`` / ``seg-binary`` (and disturbed ``dilate`` / ``erode`` variants) — region-based
  segmentation maps, seed 001 Algorithm 1 and Table 4: :func:`segmentation_map`.
- ``moments-chaumette`` / ``moments-tahri`` — angular image-moment maps per cell, seed 001
  Algorithm 3, ``(s_x, s_y, α)`` or ``(τ, ξ, α)``: :func:`moment_maps`, scaled to 0–255 by
  :class:`MomentNormalization` (eq. 10); :func:`moment_features` gives the features of one region.
- ``surf`` / ``brisk`` / ``orb`` / ``sift`` / ``akaze`` — Gaussian feature-point maps, seed 000
  Alg. 1 and seed 001 Alg. 2: :func:`surf_keypoints` (our Fast-Hessian), :func:`point_map`,
  :func:`point_maps`.

:mod:`.stack` builds the fused network input from images and maps. :class:`MapSpec` names a kind with its parameters; :func:`compute_maps` caches the maps of every
image of a dataset beside it and :func:`load_maps` opens them.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Where each public name lives; imported on first use (segmentation and moments load scipy,
#: scikit-image and OpenCV, which serving a no-map policy or printing --help does not need).
_LAZY = {
    "KINDS": "kinds", "MapSpec": "kinds", "MomentNormalization": "moments", "moment_features": "moments",
    "moment_maps": "moments", "DETECTORS": "points", "detect_points": "points", "hessian_response": "points",
    "point_map": "points", "point_maps": "points", "surf_keypoints": "points", "segmentation_map": "segmentation",
    "StoredMaps": "store", "compute_maps": "store", "load_maps": "store",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["KINDS", "DETECTORS", "MapSpec", "MomentNormalization", "StoredMaps", "compute_maps", "detect_points",
           "hessian_response", "load_maps", "moment_features", "moment_maps", "point_map", "point_maps",
           "segmentation_map", "surf_keypoints"]
