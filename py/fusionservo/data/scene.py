"""A planar scene seen by a pinhole camera: the source of every synthetic view (seed 000 §3).

A :class:`Scene` is a reference RGB image, the world-frame pose ``wTc_ref`` of the camera that
took it, the intrinsics ``K`` and the scene plane ``n_wᵀX = d_w``. Any other camera pose is
rendered by the plane-induced homography (seed 000 eqs. 3–5) in Rust, with the pixels that have
no source filled by the reference's dominant colour (k-means, the largest cluster's centroid).

Defaults, all configurable:

- world frame: z up, the table is the plane z = 0 (``n_w = (0, 0, 1)``, ``d_w = 0``);
- reference pose ``(0, 0, 0.746, π, 0, 0)``: 0.746 m above the table (seed 000's reference
  pose is 0.746 m high), optical axis straight down;
- working size 227×227 (seed 000); a photograph of another aspect ratio is centre-cropped to the
  working aspect, then resized with area averaging;
- intrinsics: square pixels, 60° horizontal field of view, principal point at the image centre
  ``((W−1)/2, (H−1)/2)`` (pixel origin at the top-left pixel centre);
- background colour: k-means with k = 3, seed 0, at most 50 iterations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import _core
from .. import geometry as g
from .._io import as_float_array, batch, check_rgb

#: Real photographs bundled with scikit-image, usable as ``builtin:NAME``.
BUILTIN_SCENES = ("coffee", "astronaut", "chelsea", "rocket", "immunohistochemistry", "hubble_deep_field", "retina",
                  "motorcycle", "camera", "brick", "grass", "gravel", "moon", "coins", "clock", "page")
#: Grey photographs among them: their one channel is repeated into R, G and B.
GREY_BUILTINS = frozenset({"camera", "brick", "grass", "gravel", "moon", "coins", "clock", "page"})
DEFAULT_SCENE = "builtin:coffee"
DEFAULT_POSE = (0.0, 0.0, 0.746, math.pi, 0.0, 0.0)
DEFAULT_SIZE = 227
DEFAULT_FOV_DEG = 60.0
DEFAULT_PLANE = ((0.0, 0.0, 1.0), 0.0)
DEFAULT_KMEANS = {"k": 3, "seed": 0, "max_iter": 50}


def load_image(spec: str) -> np.ndarray:
    """The RGB uint8 image named by ``spec``: ``builtin:NAME``, ``dead-leaves:SEED`` (a procedural
    texture, :mod:`.procedural`) or a file path (PNG, JPEG, …)."""
    from .procedural import DEAD_LEAVES, dead_leaves, parse_dead_leaves

    if spec.startswith(DEAD_LEAVES):
        image = dead_leaves(parse_dead_leaves(spec))
    elif spec.startswith("builtin:"):
        name = spec.split(":", 1)[1]
        if name not in BUILTIN_SCENES:
            raise ValueError(f"unknown built-in scene {name!r}; choose one of {', '.join(BUILTIN_SCENES)}")
        import skimage.data

        # motorcycle: the left view of the Middlebury stereo pair scikit-image ships.
        image = skimage.data.stereo_motorcycle()[0] if name == "motorcycle" else getattr(skimage.data, name)()
        if name in GREY_BUILTINS:
            image = np.repeat(image[..., None], 3, axis=2)
    else:
        import cv2

        path = Path(spec)
        if path.is_dir():
            raise ValueError(f"scene {spec} is a folder; expected an image file (PNG, JPEG, …) or builtin:NAME")
        if not path.is_file():
            raise FileNotFoundError(f"scene image not found: {spec}")
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise ValueError(f"cannot decode scene image {spec} (expected PNG, JPEG, TIFF, …)")
        image = raw
        if raw.ndim == 3 and raw.shape[2] == 3:
            image = cv2.cvtColor(raw, cv2.COLOR_BGR2RGB)
    return check_rgb(image, f"scene image {spec}")


def fit_to_size(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Centre-crops ``image`` to the aspect ``width/height``, then resizes it with area averaging."""
    import cv2

    h, w = image.shape[:2]
    if w * height > h * width:  # too wide: crop columns
        cw = max(1, round(h * width / height))
        x0 = (w - cw) // 2
        image = image[:, x0 : x0 + cw]
    else:
        ch = max(1, round(w * height / width))
        y0 = (h - ch) // 2
        image = image[y0 : y0 + ch]
    interp = cv2.INTER_AREA if image.shape[0] >= height else cv2.INTER_LINEAR
    return np.ascontiguousarray(cv2.resize(image, (width, height), interpolation=interp))


def intrinsics(height: int, width: int, fov_deg: float = DEFAULT_FOV_DEG) -> np.ndarray:
    """Pinhole ``K`` with square pixels, horizontal field of view ``fov_deg`` and a centred principal point."""
    if not 1.0 <= fov_deg <= 170.0:
        raise ValueError(f"fov_deg must be in [1, 170] degrees, got {fov_deg}")
    f = (width / 2) / math.tan(math.radians(fov_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def _size(size: int | tuple[int, int]) -> tuple[int, int]:
    plain = np.asarray(size).tolist()  # numpy scalars become Python numbers, also in the message
    hw = plain if isinstance(plain, list) else [plain, plain]
    if len(hw) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and float(v).is_integer()
                               and v >= 8 for v in hw):
        raise ValueError(f"image size must be integers ≥ 8 (H, W), got {plain}")
    return int(hw[0]), int(hw[1])


@dataclass(frozen=True)
class Scene:
    """A reference view of a plane, able to render the view from any camera pose."""

    name: str
    image: np.ndarray  # H×W×3 uint8, the reference view at the working size
    K: np.ndarray  # 3×3 intrinsics at the working size
    reference_pose: np.ndarray  # (6,) world-frame pose of the reference camera
    plane_normal: np.ndarray  # (3,) unit normal n_w of the plane n_wᵀX = d_w
    plane_distance: float  # d_w
    fill: np.ndarray  # (3,) uint8 colour of pixels with no source
    kmeans: dict
    fill_given: bool = False  # the fill was given (not the k-means colour): a rebuild keeps it

    @classmethod
    def load(
        cls,
        spec: str = DEFAULT_SCENE,
        size: int | tuple[int, int] = DEFAULT_SIZE,
        pose: tuple[float, ...] | np.ndarray = DEFAULT_POSE,
        fov_deg: float = DEFAULT_FOV_DEG,
        plane: tuple[tuple[float, float, float], float] = DEFAULT_PLANE,
        kmeans: dict | None = None,
    ) -> "Scene":
        """Builds a scene from ``builtin:NAME`` or an image path; see the module docstring for defaults."""
        h, w = _size(size)
        image = fit_to_size(load_image(spec), h, w)
        km = {**DEFAULT_KMEANS, **(kmeans or {})}
        return cls.from_image(spec, image, intrinsics(h, w, fov_deg), pose, plane, km)

    @classmethod
    def from_image(cls, name: str, image: np.ndarray, K: np.ndarray, pose, plane=DEFAULT_PLANE, kmeans: dict | None = None,
                   fill=None) -> "Scene":
        """A scene from an RGB array already at the working size, validating every part; ``fill``
        (RGB) replaces the k-means background colour (a mesh scene's planar approximation keeps the
        mesh's)."""
        image = check_rgb(image, "reference image")
        K = as_float_array(K, "K")
        if K.shape != (3, 3) or abs(np.linalg.det(K)) < 1e-12:
            raise ValueError(f"K must be an invertible 3×3 matrix, got shape {K.shape}")
        pose = as_float_array(pose, "pose")
        if pose.shape != (6,):
            raise ValueError(f"pose must be (x, y, z, φ, θ, ψ), got shape {pose.shape}")
        normal = as_float_array(plane[0], "plane normal")
        if normal.shape != (3,) or np.linalg.norm(normal) < 1e-9:
            raise ValueError(f"plane normal must be a non-zero 3-vector, got {normal.tolist()}")
        normal = normal / np.linalg.norm(normal)
        distance = float(as_float_array(plane[1], "plane distance"))
        km = {**DEFAULT_KMEANS, **(kmeans or {})}
        if int(km["k"]) < 1 or int(km["max_iter"]) < 1:
            raise ValueError(f"k-means needs k ≥ 1 and max_iter ≥ 1, got k = {km['k']}, max_iter = {km['max_iter']}")
        fill_given = fill is not None
        if fill is None:
            fill = np.asarray(_core.dominant_color(image, int(km["k"]), int(km["seed"]), int(km["max_iter"])), np.uint8)
        else:
            fill = np.asarray(fill)
            if fill.shape != (3,) or not np.all((fill >= 0) & (fill <= 255)) or not np.all(fill == np.round(fill)):
                raise ValueError(f"fill must be an RGB triple of integers in [0, 255], got {fill.tolist()}")
            fill = fill.astype(np.uint8)
        scene = cls(name, image, K, pose, normal, distance, fill, km, fill_given)
        scene.core_args()  # Rust validates the rest once, e.g. that the reference camera looks at the plane
        return scene

    @property
    def size(self) -> tuple[int, int]:
        """Working image size ``(H, W)``."""
        return self.image.shape[0], self.image.shape[1]

    def render(self, poses: np.ndarray) -> np.ndarray:
        """Views ``(..., H, W, 3)`` uint8 from world-frame camera poses ``(..., 6)`` or ``(..., 4, 4)``.

        Batches render in Rust on all cores with the GIL released. A pose whose camera does not
        see the plane in front of it raises ``ValueError``.
        """
        lead, (flat,) = batch([(poses, [(6,), (4, 4)], "poses")])
        mats = g.pose_to_matrix(flat) if flat.shape[1] == 6 else flat.reshape(-1, 4, 4)
        out = _core.render_views(self.core_args(), np.ascontiguousarray(mats.reshape(-1, 16), np.float64))
        return out.reshape(lead + self.image.shape)

    def core_args(self) -> "_core.Scene":
        """The scene as the Rust bindings take it (renderer and servo loop alike): a ``_core.Scene``
        built and validated once per scene, then reused."""
        handle = self.__dict__.get("_core_scene")
        if handle is None:
            handle = _core.Scene(np.ascontiguousarray(self.image), np.ascontiguousarray(self.K, np.float64),
                                 np.ascontiguousarray(g.pose_to_matrix(self.reference_pose), np.float64),
                                 np.ascontiguousarray(self.plane_normal, np.float64), float(self.plane_distance),
                                 np.ascontiguousarray(self.fill, np.uint8))
            object.__setattr__(self, "_core_scene", handle)
        return handle

    def describe(self) -> dict:
        """The scene's parameters as JSON-able values (the image itself is stored separately)."""
        return {
            "scene": self.name,
            "image_size": list(self.size),
            "K": self.K.tolist(),
            "reference_pose": self.reference_pose.tolist(),
            "plane": {"normal_world": self.plane_normal.tolist(), "distance_world": self.plane_distance},
            "background": {"fill_rgb": [int(c) for c in self.fill], "kmeans": {k: int(v) for k, v in self.kmeans.items()},
                           **({"fill_given": True} if self.fill_given else {})},
        }


def scene_from_description(image: np.ndarray, d: dict) -> Scene:
    """Rebuilds a :class:`Scene` from :meth:`Scene.describe` and its reference image."""
    plane = (d["plane"]["normal_world"], d["plane"]["distance_world"])
    fill = d["background"]["fill_rgb"] if d["background"].get("fill_given") else None
    return Scene.from_image(d["scene"], image, np.array(d["K"]), np.array(d["reference_pose"]), plane,
                            d["background"]["kmeans"], fill)


__all__ = ["Scene", "BUILTIN_SCENES", "DEFAULT_SCENE", "DEFAULT_POSE", "DEFAULT_SIZE", "DEFAULT_FOV_DEG",
           "load_image", "fit_to_size", "intrinsics", "scene_from_description"]
