"""Feature-point maps (seed 000 Alg. 1, seed 001 Alg. 2): grey image → detector → a Gaussian of
side ``f_s`` and std ``f_sd`` on each point → pixel-wise max → 0–255 map.

SURF is our own Fast-Hessian detector in Rust (OpenCV's SURF is non-free and absent from the
PyPI wheels), with OpenCV's conventions and defaults; BRISK, ORB, SIFT and AKAZE come from OpenCV.

Kernel scaling rule: seed 000 used ``f_s = 73``, ``f_sd = 5`` on 1280×720 images (73 ≈ 10 % of
the short side). Both scale with ``min(H, W) / 720``: ``f_s`` is the odd integer nearest to
``0.1·min(H, W)`` (23 at 227×227) and ``f_sd = 5·min(H, W)/720`` (1.58 at 227×227).
"""

from __future__ import annotations

import threading

import numpy as np

from .. import _core
from .._io import rgb_to_grey

DETECTORS = ("surf", "brisk", "orb", "sift", "akaze")
#: The short side of the images the papers' sizes were tuned on (1280×720).
PAPER_SHORT_SIDE = 720
PAPER_F_SD = 5.0


def _check_gray(gray: np.ndarray) -> np.ndarray:
    g = np.asarray(gray)
    if g.ndim != 2 or g.dtype != np.uint8:
        raise ValueError(f"gray must be an H×W uint8 image, got shape {g.shape} dtype {g.dtype}")
    if g.size == 0:
        raise ValueError(f"gray is empty: shape {g.shape}")
    return np.ascontiguousarray(g)


def default_kernel(shape: tuple[int, int]) -> tuple[int, float]:
    """``(f_s, f_sd)`` for an image of ``shape`` by the scaling rule of the module docstring."""
    h, w = shape[:2]
    return int(_core.default_kernel_side(int(w), int(h))), PAPER_F_SD * min(h, w) / PAPER_SHORT_SIDE


def surf_keypoints(gray: np.ndarray, hessian_threshold: float = 100.0, n_octaves: int = 4, n_octave_layers: int = 3) -> np.ndarray:
    """SURF (Fast-Hessian) keypoints of an 8-bit grey image, as float ``(N, 5)`` rows
    ``(x, y, size, response, laplacian_sign)`` sorted by response, strongest first.

    Parameters mean what they mean in OpenCV's ``SURF_create``; x is the column and y the row,
    origin at the top-left pixel centre.
    """
    return _core.surf_keypoints(_check_gray(gray), float(hessian_threshold), int(n_octaves), int(n_octave_layers))


def hessian_response(gray: np.ndarray, filter_size: int, step: int = 1, paper_normalization: bool = False) -> np.ndarray:
    """``det`` of the box Hessian of one filter side (OpenCV's ``calcLayerDetAndTrace``).

    With ``paper_normalization`` each lobe is divided by ``filter_size²`` (Bay et al.,
    scikit-image) instead of by its own area (OpenCV).
    """
    return _core.hessian_response(_check_gray(gray), int(filter_size), int(step), bool(paper_normalization))


def point_map(points_xy: np.ndarray, shape: tuple[int, int], f_s: int, f_sd: float) -> np.ndarray:
    """uint8 map of ``shape`` with a Gaussian (side ``f_s``, odd; std ``f_sd``; peak 255) on each
    point ``(x, y)``, combined by pixel-wise max (seed 000 Alg. 1). Points outside are ignored."""
    p = np.asarray(points_xy, np.float64)
    if p.size == 0:
        p = p.reshape(0, 2)
    if p.ndim != 2 or p.shape[1] < 2:
        raise ValueError(f"points_xy must be (N, 2) (x, y), got shape {p.shape}")
    h, w = int(shape[0]), int(shape[1])
    if h <= 0 or w <= 0:
        raise ValueError(f"shape must be positive (H, W), got {shape}")
    return _core.point_map(np.ascontiguousarray(p[:, :2]), h, w, int(f_s), float(f_sd))


_THREAD = threading.local()


def _opencv_detector(name: str):
    """One detector per kind and thread: BRISK's constructor alone costs ~25 ms."""
    import cv2

    cache = _THREAD.__dict__.setdefault("detectors", {})
    if name in cache:
        return cache[name]
    factories = {"brisk": cv2.BRISK_create, "orb": lambda: cv2.ORB_create(nfeatures=500), "sift": cv2.SIFT_create,
                 "akaze": cv2.AKAZE_create}
    cache[name] = factories[name]()
    return cache[name]


def detect_points(gray: np.ndarray, detector: str = "surf", **params) -> np.ndarray:
    """``(N, 2)`` keypoint positions ``(x, y)`` of ``detector`` on an 8-bit grey image.

    ``params`` go to :func:`surf_keypoints` for SURF; OpenCV's detectors use their defaults
    (ORB with 500 features).
    """
    if detector not in DETECTORS:
        raise ValueError(f"detector must be one of {DETECTORS}, got {detector!r}")
    gray = _check_gray(gray)
    if detector == "surf":
        return surf_keypoints(gray, **params)[:, :2]
    if params:
        raise ValueError(f"detector {detector!r} takes no parameters, got {sorted(params)}")
    kps = _opencv_detector(detector).detect(gray, None)
    return np.array([k.pt for k in kps], np.float64).reshape(-1, 2)


def point_maps(images: np.ndarray, detector: str = "surf", f_s: int | None = None, f_sd: float | None = None,
               **params) -> np.ndarray:
    """Point maps ``(N, H, W)`` uint8 of RGB images ``(N, H, W, 3)``; SURF runs batched in Rust."""
    a = np.asarray(images)
    if a.ndim != 4 or a.shape[-1] != 3 or a.dtype != np.uint8:
        raise ValueError(f"images must be N×H×W×3 uint8, got shape {a.shape} dtype {a.dtype}")
    d_fs, d_sd = default_kernel(a.shape[1:3])
    f_s, f_sd = f_s or d_fs, f_sd or d_sd
    grays = np.stack([rgb_to_grey(im, "images") for im in a]) if len(a) else np.zeros(a.shape[:3], np.uint8)
    if detector == "surf":
        return _core.surf_maps(np.ascontiguousarray(grays), int(f_s), float(f_sd), float(params.get("hessian_threshold", 100.0)),
                               int(params.get("n_octaves", 4)), int(params.get("n_octave_layers", 3)), None)
    return np.stack([point_map(detect_points(g, detector, **params), g.shape, f_s, f_sd) for g in grays]) if len(a) \
        else np.zeros(a.shape[:3], np.uint8)
