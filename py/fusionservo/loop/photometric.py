"""Photometric visual servoing: the grey level of every pixel is the visual feature.

Collewet & Marchand, "Photometric visual servoing", IEEE T-RO 27(4), 2011 (ViSP's
``vpFeatureLuminance`` and its ``photometricVisualServoing`` example). Under a Lambertian,
temporally constant lighting the optical-flow constraint gives, per pixel,

    İ = L_I · ξ,   L_I = −(∇I_x · L_x + ∇I_y · L_y)

with ``ξ = (v, ω)`` the camera twist (current camera frame, see CONVENTIONS), ``∇I`` the image
gradient in normalized coordinates and ``L_x``, ``L_y`` the rows of a point's interaction matrix
(Chaumette & Hutchinson 2006, eq. 11) at normalized ``(x, y)`` and depth ``Z``:

    L_x = [−1/Z, 0, x/Z, xy, −(1+x²), y],   L_y = [0, −1/Z, y/Z, 1+y², −xy, −x].

The control law is the paper's Levenberg–Marquardt step with ``L`` taken at the desired image
(``L_I*``, constant, so it is computed once per desired image):

    ξ = −λ (H + μ·diag(H))⁻¹ L_I*ᵀ (I − I*),   H = L_I*ᵀ L_I*.

Only the two images, the intrinsics and the depth of the desired view (e.g. from the known
plane) are used: no ground-truth pose.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np

from .._io import as_float_array, check_rgb

#: ITU-R BT.601 luma weights (R, G, B).
LUMA_601 = np.array([0.299, 0.587, 0.114])


def luma(rgb: np.ndarray) -> np.ndarray:
    """H×W float64 grey level (0–255) of an H×W×3 uint8 RGB image, ITU-R BT.601 weights, unrounded."""
    return check_rgb(rgb, "image").astype(np.float64) @ LUMA_601


def plane_depth(K: np.ndarray, shape: tuple[int, int], normal: np.ndarray, distance: float) -> np.ndarray:
    """H×W depth ``Z`` of the plane ``nᵀX = d`` (camera coordinates) along each pixel's ray.

    A pixel's ray is ``X = Z·(x, y, 1)`` with ``(x, y, 1) = K⁻¹(u, v, 1)``, so ``Z = d / nᵀ(x, y, 1)``.
    Raises ``ValueError`` if some pixel's ray does not meet the plane in front of the camera.
    """
    K = _check_K(K)
    h, w = (int(s) for s in shape)
    n = as_float_array(normal, "plane normal")
    if n.shape != (3,) or np.linalg.norm(n) < 1e-12:
        raise ValueError(f"plane normal must be a non-zero 3-vector, got {n.tolist()}")
    x, y = _normalized_grid(K, h, w)
    z = float(distance) / (n[0] * x + n[1] * y + n[2])
    if not (np.isfinite(z).all() and (z > 0).all()):
        raise ValueError(f"the plane n·X = {float(distance)} with n = {n.tolist()} is not in front of the camera at every pixel")
    return z


def scene_depth(scene, pose: np.ndarray | None = None) -> np.ndarray:
    """Depth map of ``scene`` seen from the world-frame camera ``pose`` (default: the reference pose).

    A planar scene: with ``wTc = (R, p)`` the world plane ``n_wᵀX = d_w`` is ``(Rᵀn_w)ᵀX = d_w − n_wᵀp``
    in camera coordinates. A mesh scene: its rendered depth, pixels that see nothing given the
    median depth (their grey level is the constant fill, so they add no gradient but the silhouette's).
    """
    from .. import geometry as g

    if hasattr(scene, "render_rgbd"):
        z = scene.render_rgbd(scene.reference_pose if pose is None else pose).depth.astype(np.float64)
        if not np.isfinite(z).any():
            raise ValueError("the mesh scene shows nothing from this pose: no depth for the photometric servo")
        return np.where(np.isfinite(z), z, np.nanmedian(z))
    t = g.pose_to_matrix(scene.reference_pose if pose is None else pose)
    rot, p = t[:3, :3], t[:3, 3]
    return plane_depth(scene.K, scene.size, rot.T @ scene.plane_normal, scene.plane_distance - scene.plane_normal @ p)


def _check_K(K: np.ndarray) -> np.ndarray:
    K = as_float_array(K, "K")
    if K.shape != (3, 3):
        raise ValueError(f"K must be a 3×3 pixel intrinsics matrix, got shape {K.shape}")
    # The gradient conversion below multiplies by fx, fy only: no skew.
    if not (K[0, 0] > 0 and K[1, 1] > 0 and K[0, 1] == 0 and np.array_equal(K[2], [0, 0, 1]) and K[1, 0] == 0):
        raise ValueError(f"K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 (no skew), got {K.tolist()}")
    return K


def _normalized_grid(K: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]


class PhotometricServo:
    """Photometric visual servoing (Collewet & Marchand 2011) as the loop's callable
    ``(current_rgb, desired_rgb) → (6,)`` twist ``(v, ω)`` in the current camera frame.

    Parameters
    ----------
    K : 3×3 pixel intrinsics (no skew).
    depth : depth ``Z`` (m) of the desired view, a positive scalar (fronto-parallel plane) or an
        H×W map (see :func:`plane_depth`, :func:`scene_depth`).
    lam, mu : gain ``λ`` and Levenberg–Marquardt damping ``μ`` of the control law.
    sigma : std (px) of the Gaussian blur applied to both grey images; it widens the basin of
        convergence (the paper's images are smoothed before the gradient is taken).
    border : pixels excluded at each side: the blur and the gradient are invalid there, and a moved
        camera sees the renderer's constant fill colour first at the border (ViSP's default: 10).

    After each call ``last_cost`` holds :meth:`cost` of that call's images. Everything that depends
    on the desired image (features, ``L_I*``, the gain matrix) is cached by the image's content.
    """

    name = "photometric"

    def __init__(self, K: np.ndarray, depth: float | np.ndarray, lam: float = 0.8, mu: float = 0.01,
                 sigma: float = 1.5, border: int = 10):
        self.K = _check_K(K)
        z = as_float_array(depth, "depth")
        if z.ndim not in (0, 2) or not (z > 0).all():
            raise ValueError(f"depth must be a positive scalar or a positive H×W map (m), got shape {z.shape}, min {z.min() if z.size else None}")
        self.depth = z
        for label, value in (("lam", lam), ("sigma", sigma)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{label} must be finite and > 0, got {value}")
        if not (math.isfinite(mu) and mu >= 0):
            raise ValueError(f"mu must be finite and ≥ 0, got {mu}")
        if int(border) != border or border < 1:
            raise ValueError(f"border must be an integer ≥ 1 (pixels), got {border}")
        self.lam, self.mu, self.sigma, self.border = float(lam), float(mu), float(sigma), int(border)
        self.last_cost: float | None = None
        self._desired: tuple[bytes, np.ndarray, np.ndarray, np.ndarray] | None = None

    @classmethod
    def for_scene(cls, scene, pose: np.ndarray | None = None, **kwargs) -> "PhotometricServo":
        """The servo for ``scene``'s ``K`` with the depth map of its plane seen from the desired ``pose``
        (default: the reference pose) — the plane a user would measure, not the current pose."""
        return cls(scene.K, scene_depth(scene, pose), **kwargs)

    def feature(self, rgb: np.ndarray) -> np.ndarray:
        """The H×W feature image: BT.601 grey (0–255, float) blurred by a Gaussian of std ``sigma``."""
        import cv2

        return cv2.GaussianBlur(luma(rgb), (0, 0), self.sigma, borderType=cv2.BORDER_REFLECT)

    def _check_pair(self, current: np.ndarray, desired: np.ndarray) -> None:
        current, desired = check_rgb(current, "current image"), check_rgb(desired, "desired image")
        if current.shape != desired.shape:
            raise ValueError(f"current and desired images must have the same shape, got {current.shape} and {desired.shape}")
        if self.depth.ndim == 2 and self.depth.shape != desired.shape[:2]:
            raise ValueError(f"depth map must be H×W like the images {desired.shape[:2]}, got {self.depth.shape}")
        h, w = desired.shape[:2]
        if min(h, w) <= 2 * self.border + 2:
            raise ValueError(f"images of {h}×{w} leave no pixels inside a {self.border}-pixel border: need > {2 * self.border + 2} per side")

    def _interior(self, a: np.ndarray) -> np.ndarray:
        b = self.border
        return a[b:-b, b:-b].ravel()

    def interaction(self, desired: np.ndarray) -> np.ndarray:
        """``L_I*`` (N×6): one row per used pixel of the desired image, row-major inside the border."""
        check_rgb(desired, "desired image")
        i_star = self.feature(desired)
        h, w = i_star.shape
        # Central differences, pixels → normalized units (∂I/∂x = fx·∂I/∂u).
        gv, gu = np.gradient(i_star)
        ix, iy = self._interior(gu) * self.K[0, 0], self._interior(gv) * self.K[1, 1]
        x, y = (self._interior(c) for c in _normalized_grid(self.K, h, w))
        zinv = 1.0 / (self._interior(self.depth) if self.depth.ndim == 2 else np.full_like(x, float(self.depth)))
        lx = np.stack([-zinv, np.zeros_like(x), x * zinv, x * y, -(1 + x * x), y], axis=1)
        ly = np.stack([np.zeros_like(x), -zinv, y * zinv, 1 + y * y, -x * y, -x], axis=1)
        return -(ix[:, None] * lx + iy[:, None] * ly)

    def _desired_terms(self, desired: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(s*, G)`` for the desired image, ``G = (H + μ·diag(H))⁻¹ L_I*ᵀ`` (6×N), cached by content."""
        key = hashlib.blake2b(desired.tobytes() + str(desired.shape).encode(), digest_size=16).digest()
        if self._desired is None or self._desired[0] != key:
            lmat = self.interaction(desired)
            hess = lmat.T @ lmat
            gain = np.linalg.solve(hess + self.mu * np.diag(np.diag(hess)), lmat.T)
            s_star = self._interior(self.feature(desired))
            self._desired = (key, s_star, gain, lmat)
        return self._desired[1], self._desired[2]

    def error(self, current: np.ndarray, desired: np.ndarray) -> np.ndarray:
        """``I − I*`` (N,) over the used pixels, grey levels 0–255."""
        self._check_pair(current, desired)
        s_star, _ = self._desired_terms(desired)
        return self._interior(self.feature(current)) - s_star

    def cost(self, current: np.ndarray, desired: np.ndarray) -> float:
        """Photometric cost: mean squared grey error ``mean((I − I*)²)`` over the used pixels (0–255 scale)."""
        e = self.error(current, desired)
        return float(e @ e / e.size)

    def contrast(self, desired: np.ndarray) -> float:
        """``2·var(I*)`` over the used pixels: the expected :meth:`cost` between two unrelated
        images with the desired image's statistics, the cost's natural scale on a given scene."""
        check_rgb(desired, "desired image")
        s_star, _ = self._desired_terms(desired)
        return float(2 * np.var(s_star))

    def __call__(self, current: np.ndarray, desired: np.ndarray) -> np.ndarray:
        e = self.error(current, desired)
        _, gain = self._desired_terms(desired)
        self.last_cost = float(e @ e / e.size)
        return -self.lam * (gain @ e)


__all__ = ["PhotometricServo", "luma", "plane_depth", "scene_depth", "LUMA_601"]
