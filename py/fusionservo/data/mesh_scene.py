"""Mesh scenes (issue 13): textured triangle meshes rendered by the Rust rasterizer
(``crates/fusionservo-render``) to RGB, metric depth and instance masks — real 3-D structure
where :class:`~fusionservo.data.scene.Scene` has one plane.

A :class:`MeshScene` holds posed meshes, the camera intrinsics ``K`` and image size its views use,
and a reference pose (the camera the scene was captured from, or the planar scene's reference).
Sources:

- an RGB-D capture (:meth:`MeshScene.from_rgbd`): every ``step``-th pixel back-projected with its
  depth (``X = Z·K⁻¹(u, v, 1)``) to a vertex, textured by the full-resolution image; grid cells
  whose depths are unknown or jump by more than ``max_jump`` (relative) are dropped, so no
  triangle bridges a foreground edge and the background behind it, and flat blocks of cells
  merge into larger ones (:mod:`~fusionservo.data.depth_mesh`, ``flat_tolerance``). The
  capture's camera is the scene's reference camera, placed at a world pose the UR5 reaches (the
  mesh moves with it);
- a file ``PATH.npz`` with ``rgb`` (H×W×3 uint8), ``depth`` (H×W metres; NaN or 0 = unknown)
  and ``K`` (3×3 pixels) (:meth:`MeshScene.load`);
- ``rgbd:motorcycle``: the Middlebury 2014 "Motorcycle" stereo pair scikit-image ships, at a
  quarter of its 2964×2000 resolution (:func:`motorcycle`, :func:`motorcycle_capture`) —
  ``builtin:motorcycle`` remains its left image as a planar photograph;
- a planar :class:`~fusionservo.data.scene.Scene` as two triangles (:meth:`MeshScene.from_planar`),
  to compare the two renderers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import _core
from .. import geometry as g
from .._io import as_float_array, batch, check_rgb
from .depth_mesh import grid_mesh
from .scene import DEFAULT_POSE, Scene

#: Middlebury 2014 "Motorcycle" calibration (calib.txt) at its full 2964×2000 resolution.
MOTORCYCLE_FULL = {"f": 3979.911, "cx0": 1244.772, "cx1": 1369.115, "cy": 1019.507, "baseline_m": 0.193001,
                   "doffs": 124.343, "width": 2964, "height": 2000}
#: Relative depth step across one grid cell above which a capture's cell is not meshed.
DEFAULT_MAX_JUMP = 0.05
#: Relative inverse-depth error within which a capture's flat grid blocks merge into larger cells
#: (:mod:`~fusionservo.data.depth_mesh`); 0 meshes every cell.
DEFAULT_FLAT_TOLERANCE = 2e-3
#: The scene spec of the Middlebury motorcycle as a mesh (``builtin:motorcycle`` is its left view
#: as a planar photograph, :data:`~fusionservo.data.scene.BUILTIN_SCENES`).
MOTORCYCLE_SPEC = "rgbd:motorcycle"
DEFAULT_NEAR = 0.01


@dataclass(frozen=True)
class RGBD:
    """Views of a mesh scene: ``rgb`` ``(..., H, W, 3)`` uint8, ``depth`` ``(..., H, W)`` float32
    metres along the optical axis (NaN where nothing is seen), ``mask`` ``(..., H, W)`` uint16
    instance ids (0 = background)."""

    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray


@dataclass(frozen=True)
class MeshObject:
    """One posed mesh: its ``_core.Mesh``, world pose ``wTo`` (4×4) and instance id (≥ 1)."""

    mesh: "_core.Mesh"
    pose: np.ndarray
    id: int


class MeshScene:
    """Posed meshes seen through a pinhole camera ``K`` of ``size = (H, W)``; see the module
    docstring. ``reference_pose`` is the 6-vector world pose of the reference camera."""

    def __init__(self, name: str, objects: list[MeshObject], K: np.ndarray, size: tuple[int, int],
                 reference_pose=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), fill=(0, 0, 0), near: float = DEFAULT_NEAR,
                 light_direction=None, ambient: float = 0.3):
        K = as_float_array(K, "K")
        if K.shape != (3, 3):
            raise ValueError(f"K must be 3×3, got shape {K.shape}")
        h, w = (int(s) for s in size)
        pose = as_float_array(reference_pose, "reference_pose")
        if pose.shape != (6,):
            raise ValueError(f"reference_pose must be (x, y, z, φ, θ, ψ), got shape {pose.shape}")
        self.name, self.objects, self.K, self.size = name, list(objects), K, (h, w)
        self.reference_pose, self.fill, self.near, self.ambient = pose, tuple(int(c) for c in fill), float(near), float(ambient)
        self.light_direction = None if light_direction is None else tuple(float(v) for v in light_direction)
        self._core = _core.MeshScene([(o.mesh, np.ascontiguousarray(o.pose, np.float64), int(o.id)) for o in self.objects],
                                     list(self.fill), self.near, self.light_direction, self.ambient)
        self._view = None
        self._source: dict | None = None  # how load() built it, so that it can be rebuilt
        _core.render_mesh(self._core, np.ascontiguousarray(K), w, h, np.zeros((0, 16)))  # validates K and size now

    @classmethod
    def from_rgbd(cls, name: str, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, step: int = 1,
                  max_jump: float = DEFAULT_MAX_JUMP, fill=(0, 0, 0), near: float = DEFAULT_NEAR,
                  reference_pose=DEFAULT_POSE, texture_scale: float = 1.0,
                  flat_tolerance: float = DEFAULT_FLAT_TOLERANCE) -> "MeshScene":
        """The mesh of one RGB-D capture (module docstring), seen through the capture's own camera,
        which is placed at ``reference_pose`` in the world (default: the planar scenes' reference
        camera, 0.746 m above the robot's table looking down, which the UR5 reaches).
        ``texture_scale`` ≤ 1 area-averages the texture to that share of its size, for views that
        scale the capture by about as much (:meth:`load` does): a full-resolution texture seen
        at half its size aliases, as a photograph resized by point sampling would."""
        rgb = check_rgb(rgb, "rgb")
        depth = np.asarray(depth, np.float64)
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"depth must be H×W like rgb {rgb.shape[:2]}, got shape {depth.shape}")
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 1:
            raise ValueError(f"step must be an integer ≥ 1, got {step!r}")
        if not max_jump > 0:
            raise ValueError(f"max_jump must be > 0, got {max_jump}")
        if not 0 < texture_scale <= 1:
            raise ValueError(f"texture_scale must be in (0, 1], got {texture_scale}")
        positions, texcoords, triangles = grid_mesh(depth, as_float_array(K, "K"), int(step), float(max_jump), flat_tolerance)
        texture = rgb
        if texture_scale < 1:
            import cv2

            h, w = rgb.shape[:2]
            size = (max(1, round(w * texture_scale)), max(1, round(h * texture_scale)))
            texture = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
            # Pixel centres scale about the top-left pixel's corner, as in at_size.
            texcoords = (texcoords + 0.5) * (np.array(size) / (w, h)) - 0.5
        mesh = _core.Mesh(positions, np.ascontiguousarray(texcoords), triangles, np.ascontiguousarray(texture))
        pose = g.pose_to_matrix(as_float_array(reference_pose, "reference_pose"))
        return cls(name, [MeshObject(mesh, pose, 1)], K, rgb.shape[:2], reference_pose, fill=fill, near=near)

    @classmethod
    def from_planar(cls, scene) -> "MeshScene":
        """A planar :class:`~fusionservo.data.scene.Scene` as two triangles spanning its reference
        image's texel centres, seen through the same camera from the same reference pose."""
        h, w = scene.size
        corners = np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)
        ref = g.pose_to_matrix(scene.reference_pose)
        rays = np.linalg.solve(scene.K, np.c_[corners, np.ones(4)].T).T
        n_c = ref[:3, :3].T @ scene.plane_normal
        d_c = scene.plane_distance - scene.plane_normal @ ref[:3, 3]
        points = rays * (d_c / (rays @ n_c))[:, None]
        world = points @ ref[:3, :3].T + ref[:3, 3]
        mesh = _core.Mesh(np.ascontiguousarray(world), corners, np.array([[0, 1, 2], [0, 2, 3]], np.uint32),
                          np.ascontiguousarray(scene.image))
        return cls(f"mesh:{scene.name}", [MeshObject(mesh, np.eye(4), 1)], scene.K, scene.size, scene.reference_pose,
                   scene.fill)

    def planar_approximation(self) -> Scene:
        """The planar scene a homography dataset would use for this one (seed 000's recipe): the
        reference view on the fronto-parallel plane at the median depth it sees, same camera,
        reference pose and background colour (where neither shows anything, both show the same).
        Trained on it, a policy meets 3-D structure only when it servos here."""
        view = self.render_rgbd(self.reference_pose)
        depth = view.depth
        if not np.isfinite(depth).any():
            raise ValueError(f"the reference camera of {self.name!r} sees no surface: there is no depth to put a plane at")
        z = float(np.nanmedian(depth))
        ref = g.pose_to_matrix(self.reference_pose)
        axis, centre = ref[:3, 2], ref[:3, 3]
        # n_wᵀX = d_w with n_w towards the camera: the plane through centre + z·axis.
        return Scene.from_image(f"planar:{self.name}", view.rgb, self.K, self.reference_pose,
                                (-axis, float(-axis @ centre - z)), fill=self.fill)

    @classmethod
    def load(cls, spec: str, size: int | tuple[int, int] | None = None, step: int | None = None,
             max_jump: float = DEFAULT_MAX_JUMP, flat_tolerance: float = DEFAULT_FLAT_TOLERANCE) -> "MeshScene":
        """``rgbd:motorcycle`` or an RGB-D capture ``PATH.npz`` (module docstring), seen at ``size``
        (``None``: the capture's own; otherwise :meth:`at_size`). ``step``: the mesh's grid step
        in capture pixels; ``None`` picks the one whose cells span about two pixels at ``size``;
        ``flat_tolerance``: flat blocks of cells merge (:mod:`~fusionservo.data.depth_mesh`).
        The texture is area-averaged to ``size``'s scale (``from_rgbd``'s ``texture_scale``), as a
        planar scene's photograph is resized to its working size."""
        if not is_mesh_spec(spec):
            raise ValueError(f"a mesh scene is {MOTORCYCLE_SPEC} or an RGB-D capture PATH.npz, got {spec!r}")
        if spec == MOTORCYCLE_SPEC:
            cap = motorcycle_capture()
            rgb, depth, K, name = cap.left, cap.depth, cap.K_left, spec
        else:
            path = Path(spec)
            if not path.is_file():
                raise FileNotFoundError(f"no RGB-D capture at {path}")
            with np.load(path) as f:
                missing = [k for k in ("rgb", "depth", "K") if k not in f.files]
                if missing:
                    raise ValueError(f"{path} lacks {missing}; an RGB-D capture holds rgb (H×W×3 uint8), depth (H×W m) and K (3×3)")
                rgb, depth, K = f["rgb"], f["depth"].astype(np.float64), f["K"]
            depth = np.where(depth > 0, depth, np.nan)  # 0 marks unknown depth, as depth cameras write it
            name = str(path)
        target = None if size is None else _size(size)
        scale = 1.0 if target is None else max(target[0] / rgb.shape[0], target[1] / rgb.shape[1])  # at_size's
        if step is None:
            step = max(1, int(2 / max(scale, 1e-9)))
        scene = cls.from_rgbd(name, rgb, depth, K, step, max_jump, texture_scale=min(1.0, scale),
                              flat_tolerance=flat_tolerance)
        scene = scene if target is None or target == scene.size else scene.at_size(target)
        scene._source = {"spec": spec, "size": list(scene.size), "step": int(step), "max_jump": float(max_jump),
                         "flat_tolerance": float(flat_tolerance)}
        return scene

    def at_size(self, size: int | tuple[int, int]) -> "MeshScene":
        """The same meshes through the camera cropped to ``size``'s aspect ratio about the image
        centre and scaled to ``size`` (as :func:`~fusionservo.data.scene.fit_to_size` crops and
        resizes a photograph): ``f' = s·f``, ``c' = (c − offset + ½)·s − ½``."""
        h, w = _size(size)
        H, W = self.size
        s = max(h / H, w / W)  # the crop keeps the larger share of the image that fits
        x0, y0 = (W - w / s) / 2, (H - h / s) / 2
        K = self.K.copy()
        K[0, 0], K[0, 1], K[1, 1] = K[0, 0] * s, K[0, 1] * s, K[1, 1] * s
        K[0, 2], K[1, 2] = (K[0, 2] - x0 + 0.5) * s - 0.5, (K[1, 2] - y0 + 0.5) * s - 0.5
        return MeshScene(self.name, self.objects, K, (h, w), self.reference_pose, self.fill, self.near,
                         self.light_direction, self.ambient)

    @property
    def image(self) -> np.ndarray:
        """The reference view, H×W×3 uint8 (a dataset's ``reference.png``)."""
        return self.render(self.reference_pose)

    def describe(self) -> dict:
        """The scene as JSON-able values a dataset stores (:func:`scene_from_description` rebuilds
        it): only a scene :meth:`load` built from a spec can be described."""
        if self._source is None:
            raise ValueError(f"mesh scene {self.name!r} was built in code; a dataset can store only one loaded "
                             "from a spec (MeshScene.load: rgbd:motorcycle or PATH.npz)")
        return {"scene": self.name, "image_size": list(self.size), "K": self.K.tolist(),
                "reference_pose": self.reference_pose.tolist(), "plane": None, "mesh": dict(self._source),
                "background": {"fill_rgb": list(self.fill)}}

    def __reduce__(self):
        # Worker processes (DAgger rollouts) rebuild a loaded scene from its spec.
        self.describe()  # a scene built in code cannot travel: say so here, not in the worker
        src = self._source
        return (MeshScene.load, (src["spec"], tuple(src["size"]), src["step"], src["max_jump"], src["flat_tolerance"]))

    def core_args(self) -> "_core.MeshView":
        """The scene as the servo loop takes it: a ``_core.MeshView`` built once, then reused."""
        if self._view is None:
            h, w = self.size
            self._view = _core.MeshView(self._core, np.ascontiguousarray(self.K), w, h,
                                        np.ascontiguousarray(g.pose_to_matrix(self.reference_pose), np.float64))
        return self._view

    def render_rgbd(self, poses: np.ndarray, K: np.ndarray | None = None) -> RGBD:
        """Views from world-frame camera poses ``(..., 6)`` or ``(..., 4, 4)``, rendered in Rust on
        all cores with the GIL released; ``K``: another camera of the same size (a stereo pair's
        second camera), default the scene's."""
        lead, (flat,) = batch([(poses, [(6,), (4, 4)], "poses")])
        mats = g.pose_to_matrix(flat) if flat.shape[1] == 6 else flat.reshape(-1, 4, 4)
        h, w = self.size
        K = self.K if K is None else as_float_array(K, "K")
        rgb, depth, mask = _core.render_mesh(self._core, np.ascontiguousarray(K), w, h,
                                             np.ascontiguousarray(mats.reshape(-1, 16), np.float64))
        return RGBD(rgb.reshape(lead + (h, w, 3)), depth.reshape(lead + (h, w)), mask.reshape(lead + (h, w)))

    def render_stereo(self, poses: np.ndarray, baseline_m: float, K_right: np.ndarray | None = None) -> tuple[RGBD, RGBD]:
        """A rectified stereo pair per pose: the left camera at ``poses``, the right one
        ``baseline_m`` along the left camera's x axis (``wTc · T(B, 0, 0)``), through ``K_right``
        (default the scene's ``K``)."""
        if not (math.isfinite(baseline_m) and baseline_m > 0):
            raise ValueError(f"baseline_m must be a finite distance > 0, got {baseline_m}")
        lead, (flat,) = batch([(poses, [(6,), (4, 4)], "poses")])
        left = g.pose_to_matrix(flat) if flat.shape[1] == 6 else flat.reshape(-1, 4, 4)
        shift = np.eye(4)
        shift[0, 3] = baseline_m
        views = self.render_rgbd(left), self.render_rgbd(left @ shift, K_right)
        return tuple(RGBD(*(x.reshape(lead + x.shape[1:]) for x in (v.rgb, v.depth, v.mask))) for v in views)

    def render(self, poses: np.ndarray) -> np.ndarray:
        """RGB views ``(..., H, W, 3)`` uint8, as :meth:`Scene.render <fusionservo.data.scene.Scene.render>`."""
        return self.render_rgbd(poses).rgb


def scene_from_mesh_description(d: dict) -> MeshScene:
    """Rebuilds a mesh scene from :meth:`MeshScene.describe`."""
    m = d["mesh"]
    # Datasets written before flat cells merged (no "flat_tolerance") rebuild their own mesh.
    return MeshScene.load(m["spec"], tuple(m["size"]), m["step"], m["max_jump"], m.get("flat_tolerance", 0.0))


def is_mesh_spec(spec: str) -> bool:
    """Whether ``spec`` names a mesh scene (``rgbd:motorcycle`` or ``PATH.npz``) rather than a photograph."""
    return spec == MOTORCYCLE_SPEC or spec.endswith(".npz")


def _size(size: int | tuple[int, int]) -> tuple[int, int]:
    h, w = (size, size) if isinstance(size, (int, np.integer)) else size
    if int(h) < 1 or int(w) < 1:
        raise ValueError(f"size must be ≥ 1 px per side, got {size}")
    return int(h), int(w)


@dataclass(frozen=True)
class StereoCapture:
    """A rectified stereo pair with the left view's depth: ``left``, ``right`` H×W×3 uint8,
    ``depth`` H×W metres (NaN unknown), intrinsics ``K_left``, ``K_right`` and the right camera's
    pose ``right_pose`` (4×4) in the left camera's frame (in the world: ``wTc_left · right_pose``)."""

    left: np.ndarray
    right: np.ndarray
    depth: np.ndarray
    K_left: np.ndarray
    K_right: np.ndarray
    right_pose: np.ndarray


def motorcycle_capture() -> StereoCapture:
    """The Middlebury "Motorcycle" pair in scikit-image (741×500, a quarter of the full
    resolution), depth from its disparity: ``Z = f·B / (d + doffs)``, all in quarter-resolution
    pixels; the right camera ``B`` to the right of the left one, ``cx`` shifted by ``doffs``."""
    import skimage.data

    left, right, disparity = skimage.data.stereo_motorcycle()
    s = left.shape[1] / MOTORCYCLE_FULL["width"]
    c = MOTORCYCLE_FULL
    # Pixel centres scale about the top-left pixel's corner: x' = (x + 0.5)·s − 0.5.
    f, cy = c["f"] * s, (c["cy"] + 0.5) * s - 0.5
    K_left = np.array([[f, 0, (c["cx0"] + 0.5) * s - 0.5], [0, f, cy], [0, 0, 1]])
    K_right = np.array([[f, 0, (c["cx1"] + 0.5) * s - 0.5], [0, f, cy], [0, 0, 1]])
    with np.errstate(divide="ignore"):
        depth = f * c["baseline_m"] / (disparity.astype(np.float64) + c["doffs"] * s)
    depth[~np.isfinite(disparity)] = np.nan
    right_pose = np.eye(4)
    right_pose[0, 3] = c["baseline_m"]
    return StereoCapture(left, right, depth, K_left, K_right, right_pose)


def motorcycle(step: int = 1, max_jump: float = DEFAULT_MAX_JUMP,
               flat_tolerance: float = DEFAULT_FLAT_TOLERANCE) -> tuple[MeshScene, StereoCapture]:
    """``rgbd:motorcycle``: the left view of :func:`motorcycle_capture` as a mesh scene (every
    ``step``-th pixel a vertex), with the capture it was built from."""
    cap = motorcycle_capture()
    scene = MeshScene.from_rgbd(MOTORCYCLE_SPEC, cap.left, cap.depth, cap.K_left, step, max_jump,
                                flat_tolerance=flat_tolerance)
    return scene, cap
