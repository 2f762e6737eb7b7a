"""A depth-camera model for rendered depth (issue 13 item 2): what a stereo or structured-light
sensor loses and how its error grows, applied to the exact depth of
:meth:`MeshScene.render_rgbd <fusionservo.data.mesh_scene.MeshScene.render_rgbd>`.

Three effects, each with its parameter (every one can be switched off; the servo loop applies
none unless asked):

- **discontinuities**: a pixel whose depth differs from a 4-neighbour's by more than
  ``edge_jump`` (relative to the nearer of the two), or whose neighbour has no depth, is lost —
  stereo matching fails where a window straddles a depth edge;
- **silhouettes**: the ``silhouette_px`` pixels on each side of a change of instance id are lost;
- **dropout**: each remaining pixel is lost with probability ``dropout`` (specular or dark
  surfaces, independent per pixel);
- **noise**: Gaussian with ``σ_Z = noise_per_m · Z²`` — a disparity error ``σ_d`` (pixels) of a
  stereo pair with focal length ``f`` (pixels) and baseline ``B`` (metres) gives
  ``σ_Z = σ_d·Z²/(f·B)``, i.e. ``noise_per_m = σ_d/(f·B)`` (:meth:`DepthSensor.stereo`).

Lost pixels are NaN. The model is a function of its seed and the frame index.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DepthSensor:
    """Parameters of the model in the module docstring (defaults: a short-range stereo camera)."""

    edge_jump: float = 0.05
    silhouette_px: int = 1
    dropout: float = 0.01
    noise_per_m: float = 0.0015

    def __post_init__(self):
        if not (self.edge_jump > 0):
            raise ValueError(f"edge_jump must be > 0 (relative depth step; inf disables it), got {self.edge_jump}")
        if isinstance(self.silhouette_px, bool) or not isinstance(self.silhouette_px, (int, np.integer)) or self.silhouette_px < 0:
            raise ValueError(f"silhouette_px must be an integer ≥ 0, got {self.silhouette_px!r}")
        if not (0.0 <= self.dropout < 1.0):
            raise ValueError(f"dropout must be a probability in [0, 1), got {self.dropout}")
        if not (self.noise_per_m >= 0 and np.isfinite(self.noise_per_m)):
            raise ValueError(f"noise_per_m must be finite and ≥ 0, got {self.noise_per_m}")

    @classmethod
    def stereo(cls, focal_px: float, baseline_m: float, disparity_sigma_px: float = 0.1, **kwargs) -> "DepthSensor":
        """The model of a stereo pair: ``noise_per_m = σ_d / (f·B)``; other parameters as given."""
        if not (focal_px > 0 and baseline_m > 0 and disparity_sigma_px >= 0):
            raise ValueError(f"need focal_px > 0, baseline_m > 0, disparity_sigma_px ≥ 0, got {focal_px}, {baseline_m}, "
                             f"{disparity_sigma_px}")
        return cls(noise_per_m=disparity_sigma_px / (focal_px * baseline_m), **kwargs)

    def apply(self, depth: np.ndarray, mask: np.ndarray | None = None, seed: int = 0, frame: int = 0) -> np.ndarray:
        """The sensor's reading of exact ``depth`` (``H×W`` metres, NaN = nothing seen) with the
        instance ``mask`` (``H×W``, for silhouettes; ``None``: none), as float32 with NaN lost."""
        z = np.asarray(depth, np.float64)
        if z.ndim != 2:
            raise ValueError(f"depth must be H×W, got shape {z.shape}")
        if mask is not None and np.shape(mask) != z.shape:
            raise ValueError(f"mask must be H×W like depth {z.shape}, got shape {np.shape(mask)}")
        lost = ~np.isfinite(z)
        if np.isfinite(self.edge_jump):
            lost |= _discontinuities(z, self.edge_jump)
        if mask is not None and self.silhouette_px > 0:
            lost |= _dilate(_id_changes(np.asarray(mask)), self.silhouette_px - 1)
        rng = np.random.default_rng([seed, frame])
        if self.dropout > 0:
            lost |= rng.random(z.shape) < self.dropout
        out = z + rng.standard_normal(z.shape) * self.noise_per_m * z**2 if self.noise_per_m > 0 else z.copy()
        out[lost] = np.nan
        return out.astype(np.float32)


def _discontinuities(z: np.ndarray, jump: float) -> np.ndarray:
    """Pixels with a 4-neighbour farther than ``jump`` (relative to the nearer) or without depth."""
    out = np.zeros(z.shape, bool)
    for axis in (0, 1):
        a, b = np.moveaxis(z, axis, 0)[:-1], np.moveaxis(z, axis, 0)[1:]
        with np.errstate(invalid="ignore"):
            step = np.abs(a - b) > jump * np.fmin(a, b)
        edge = step | (np.isfinite(a) != np.isfinite(b))
        view = np.moveaxis(out, axis, 0)
        view[:-1] |= edge
        view[1:] |= edge
    return out


def _id_changes(mask: np.ndarray) -> np.ndarray:
    """Pixels whose instance id differs from a 4-neighbour's."""
    out = np.zeros(mask.shape, bool)
    dy, dx = mask[1:] != mask[:-1], mask[:, 1:] != mask[:, :-1]
    out[1:] |= dy
    out[:-1] |= dy
    out[:, 1:] |= dx
    out[:, :-1] |= dx
    return out


def _dilate(m: np.ndarray, r: int) -> np.ndarray:
    """``m`` grown by ``r`` pixels (square neighbourhood), with OpenCV's morphology."""
    import cv2

    if r == 0:
        return m
    return cv2.dilate(m.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)).astype(bool)
