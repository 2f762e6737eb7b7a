"""Demonstrations for seed 002 (issue 14 item 1): stereo RGB-D video of a task performed on the
objects of a table-top scene (:mod:`.objects`), watched by a mobile robot's camera from another
base pose each time (seed 002 §VII.A).

A task is a path of the manipulated object's pose ``wTo`` through keyframes (phase 0 → 1),
interpolated in SE(3) (``T_k·exp(s·log(T_k⁻¹T_{k+1}))`` with an ease-in/out ``s``), beside static
objects. Each of its demonstrations (three by default, as in the seed):

- runs at its own speed: its frame count is the task's total shared out in proportion to
  ``1/speed``, and its phase advances through a smooth monotone time warp
  ``φ(u) = u + a·sin(2πu)/(2π)`` (``|a| < 1``), so no two are aligned in time;
- adds small smooth noise to the path (a low-passed random walk, zero at both ends);
- is watched from its own robot base pose ``g_wr`` (on the floor, facing the table centre, at
  another azimuth), through the head camera ``g_rc``, so ``g_wc = g_wr·g_rc`` (seed 002 eq. 10).
  ``g_wr`` is known; ``g_wr_measured`` adds the optional localization noise.

Each frame: left and right RGB (a rectified stereo pair, ``baseline_m`` apart), the left
camera's depth through the :class:`~fusionservo.data.depth_sensor.DepthSensor` of that stereo
pair (NaN where lost), the instance mask (``u16``; the table is 1, the objects 2, 3, … in
``objects`` order, the manipulated one first, 0 = nothing) and, for evaluation only, every
object's ``wTo``. Sizes default to the seed's: 168×384 at 30 fps, 623 frames over the three
flipping-box demonstrations and 1,253 for the sweeper. No hand is rendered: the object moves
by itself.

Folder layout (``format_version`` 1, written to a hidden folder renamed into place)::

    DIR/demos.json                 task, camera, sensor, per demonstration: frames, speed, warp, g_wr, g_rc
    DIR/demo_K/left.npy            N×H×W×3 uint8      DIR/demo_K/right.npy   N×H×W×3 uint8
    DIR/demo_K/depth.npy           N×H×W float32 (m)  DIR/demo_K/mask.npy    N×H×W uint16
    DIR/demo_K/object_poses.npy    N×M×4×4 float64 (wTo of the M objects; ground truth)
    DIR/demo_K/phase.npy           N float64 (each frame's task phase: the true time alignment)
    DIR/demo_K/montage.png, preview.gif   (left view, depth, mask — for people)
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import geometry as g
from .._folders import check_replaceable, clear_leftovers, output_lock
from .._io import read_json, staged_folder
from . import objects as obj
from .depth_sensor import DepthSensor
from .mesh_scene import MeshScene

FORMAT_VERSION = 1
META = "demos.json"
DEFAULT_SIZE = (168, 384)
DEFAULT_FPS = 30.0
DEFAULT_BASELINE_M = 0.12
DEFAULT_HFOV_DEG = 75.0
#: The head camera on the robot base (x forward, z up): 1.25 m above the floor, 27° down.
HEAD_HEIGHT_M, HEAD_TILT_DEG = 1.25, 27.0
#: The table top is the world plane z = 0, the floor 0.75 m below it.
TABLE_HEIGHT_M = 0.75
#: Base azimuths about the table centre (degrees from −y) and distance of the three viewpoints.
VIEW_AZIMUTHS_DEG, VIEW_DISTANCE_M = (-35.0, 0.0, 35.0), 1.0
SPEEDS = (1.0, 0.75, 1.3)
WARPS = (0.35, -0.45, 0.25)


def _pose(x, y, z, roll=0.0, pitch=0.0, yaw=0.0) -> np.ndarray:
    return g.pose_to_matrix(np.array([x, y, z, roll, pitch, yaw], np.float64))


@dataclass(frozen=True)
class Task:
    """A task: its objects (``(name, mesh builder)``, the manipulated one first), the static
    objects' poses, the keyframes of the manipulated one and its total frame count."""

    name: str
    description: str
    objects: tuple
    static_poses: tuple
    keyframes: tuple
    frames: int

    def meshes(self) -> list:
        return [build() for _, build in self.objects]


_BOX_Z, _BLOCK = obj.BOX_SIZE[2] / 2, obj.BLOCK_SIZE[2]
_flip = [_pose(0.0, 0.0, _BOX_Z)]
for _k in range(2):  # two flips: lift, roll by π in quarter turns (log is unique below π), set down
    _x, _r = 0.06 * _k, math.pi * _k
    _flip += [_pose(_x, 0.0, 0.13, _r), _pose(_x, 0.0, 0.13, _r + math.pi / 2), _pose(_x + 0.03, 0.0, 0.13, _r + math.pi),
              _pose(_x + 0.06, 0.0, _BOX_Z, _r + math.pi)]

TASKS: dict[str, Task] = {
    "flip-box": Task("flip-box", "a box lifted and flipped over twice about its long axis (large roll)",
                     (("box", obj.box),), (), tuple(_flip), 623),
    "sweep": Task("sweep", "a sweeper pushed along the table in arcs (large yaw with translation)",
                  (("sweeper", obj.sweeper),), (),
                  (_pose(-0.25, 0.10, 0, yaw=0.0), _pose(-0.05, -0.05, 0, yaw=0.7), _pose(0.2, 0.08, 0, yaw=-0.2),
                   _pose(0.05, 0.22, 0, yaw=-0.9), _pose(-0.2, 0.05, 0, yaw=-0.3)), 1253),
    "stack-block": Task("stack-block", "a block picked up, turned and stacked on another",
                        (("block", obj.block), ("base block", lambda: obj.block(seed=5))), (_pose(0.12, 0.05, _BLOCK / 2),),
                        (_pose(-0.15, -0.05, _BLOCK / 2), _pose(-0.15, -0.05, 0.14), _pose(0.0, 0.0, 0.16, yaw=0.35),
                         _pose(0.12, 0.05, 0.14, yaw=0.65), _pose(0.12, 0.05, 1.5 * _BLOCK, yaw=0.65)), 600),
    "open-door": Task("open-door", "a door opened by 40° about its hinge and closed halfway",
                      (("door", obj.door),), (),
                      tuple(obj.door_pose(_pose(-0.15, 0.15, 0.0), a) for a in (0.0, -0.35, -0.7, -0.45)), 600),
    "move-occluded": Task("move-occluded", "a box slid and turned behind a large board that hides it from view",
                          (("box", obj.box), ("occluder", lambda: obj.box((0.34, 0.02, 0.30), seed=6))),
                          (_pose(0.0, -0.15, 0.15),),
                          (_pose(-0.28, 0.05, _BOX_Z), _pose(-0.08, 0.08, _BOX_Z, yaw=0.5), _pose(0.1, 0.02, _BOX_Z, yaw=1.0),
                           _pose(0.28, 0.06, _BOX_Z, yaw=1.55)), 600),
}


def camera_matrix(size: tuple[int, int], hfov_deg: float = DEFAULT_HFOV_DEG) -> np.ndarray:
    """Square pixels, horizontal field of view ``hfov_deg``, principal point at the centre."""
    h, w = size
    f = (w / 2) / math.tan(math.radians(hfov_deg) / 2)
    return np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])


def head_camera() -> np.ndarray:
    """``g_rc``: the OpenCV camera frame (z forward, x right, y down) in the robot base frame."""
    t = math.radians(HEAD_TILT_DEG)
    z = np.array([math.cos(t), 0.0, -math.sin(t)])
    x = np.array([0.0, -1.0, 0.0])
    out = np.eye(4)
    out[:3, :3] = np.c_[x, np.cross(z, x), z]
    out[:3, 3] = (0.1, 0.0, HEAD_HEIGHT_M)
    return out


def base_pose(azimuth_deg: float, distance_m: float = VIEW_DISTANCE_M) -> np.ndarray:
    """``g_wr``: the robot on the floor ``distance_m`` from the table centre at ``azimuth_deg``
    (0 = the −y side), facing the centre."""
    a = math.radians(azimuth_deg) - math.pi / 2
    return _pose(distance_m * math.cos(a), distance_m * math.sin(a), -TABLE_HEIGHT_M, yaw=a + math.pi)


def object_path(keyframes, phase: np.ndarray) -> np.ndarray:
    """``wTo`` at each ``phase`` in [0, 1] along ``keyframes`` (equally spaced in phase), SE(3)
    geodesics between consecutive ones with an ease-in/out (smoothstep) within each."""
    keys = np.asarray(keyframes, np.float64)
    segments = len(keys) - 1
    steps = [g.se3_log(np.linalg.inv(keys[k]) @ keys[k + 1]) for k in range(segments)]
    at = np.clip(np.asarray(phase, np.float64), 0.0, 1.0) * segments
    k = np.minimum(at.astype(int), segments - 1)
    u = at - k
    s = u * u * (3 - 2 * u)
    return keys[k] @ g.se3_exp(np.asarray(steps)[k] * s[:, None])


def _smooth_noise(rng: np.random.Generator, n: int, sigma: np.ndarray) -> np.ndarray:
    """A low-passed random walk of ``n`` steps per component, zero at both ends, RMS ≈ ``sigma``."""
    walk = np.cumsum(rng.standard_normal((n, len(sigma))), axis=0)
    kernel = np.hanning(max(3, n // 8))
    walk = np.stack([np.convolve(c, kernel / kernel.sum(), mode="same") for c in walk.T], 1)
    walk -= np.linspace(walk[0], walk[-1], n)  # pinned ends
    rms = np.sqrt((walk**2).mean(0))
    return walk * np.where(rms > 0, sigma / np.maximum(rms, 1e-12), 0.0)


def frame_counts(total: int, speeds=SPEEDS) -> list[int]:
    """``total`` frames shared out in proportion to ``1/speed`` (the largest remainders round up)."""
    share = np.array([1 / s for s in speeds]) / sum(1 / s for s in speeds) * total
    counts = np.floor(share).astype(int)
    counts[np.argsort(counts - share)[: total - counts.sum()]] += 1
    return counts.tolist()


@dataclass(frozen=True)
class DemoSettings:
    """What ``generate_demos`` varies besides the task; defaults are the seed's (module docstring)."""

    size: tuple[int, int] = DEFAULT_SIZE
    fps: float = DEFAULT_FPS
    frames: int | None = None
    seed: int = 0
    baseline_m: float = DEFAULT_BASELINE_M
    path_noise: tuple[float, float] = (0.002, math.radians(0.5))
    localization_noise: tuple[float, float] = (0.0, 0.0)
    sensor: DepthSensor | None = None

    def check(self) -> None:
        h, w = self.size
        if not (8 <= h <= 4096 and 8 <= w <= 4096):
            raise ValueError(f"size must be H×W with sides in [8, 4096], got {self.size}")
        if not (self.fps > 0 and math.isfinite(self.fps)):
            raise ValueError(f"fps must be finite and > 0, got {self.fps}")
        if self.frames is not None and self.frames < 2 * len(SPEEDS):
            raise ValueError(f"frames must be ≥ {2 * len(SPEEDS)} (two per demonstration), got {self.frames}")
        if not (self.baseline_m > 0):
            raise ValueError(f"baseline_m must be > 0, got {self.baseline_m}")
        if min(*self.path_noise, *self.localization_noise) < 0:
            raise ValueError("path_noise and localization_noise are standard deviations (m, rad) ≥ 0")


def generate_demos(out: str | os.PathLike, task: str, settings: DemoSettings | None = None, overwrite: bool = False,
                   progress: bool = True) -> "Demonstrations":
    """Renders the demonstrations of ``task`` (a key of :data:`TASKS`) into the folder ``out``
    (module docstring). A folder with the same parameters is returned as is; other parameters
    are an error unless ``overwrite``."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    settings = settings or DemoSettings()
    settings.check()
    out = Path(out)
    spec = TASKS[task]
    K = camera_matrix(settings.size)
    sensor = settings.sensor or DepthSensor.stereo(K[0, 0], settings.baseline_m)
    params = {"task": task, "size": list(settings.size), "fps": settings.fps, "frames": settings.frames or spec.frames,
              "seed": settings.seed, "baseline_m": settings.baseline_m, "path_noise": list(settings.path_noise),
              "localization_noise": list(settings.localization_noise), "sensor": dataclasses.asdict(sensor)}
    with output_lock(out):
        clear_leftovers(out)
        if check_replaceable(out, "demonstrations", overwrite):
            existing = read_json(out / META, f"{out} has no {META}")
            if {k: existing.get(k) for k in params} == json.loads(json.dumps(params)) and not overwrite:
                return load_demos(out)
            if not overwrite:
                raise ValueError(f"{out} already holds demonstrations with other parameters; pass overwrite=True "
                                 "(--overwrite) to replace them")
        return _write(out, spec, settings, K, sensor, params, progress)


def _write(out: Path, spec: Task, settings: DemoSettings, K: np.ndarray, sensor: DepthSensor, params: dict,
           progress: bool) -> "Demonstrations":
    from tqdm import tqdm

    rng = np.random.default_rng([settings.seed, 14])
    h, w = settings.size
    meshes = spec.meshes()
    table = obj.table()
    g_rc = head_camera()
    right_of_left = np.eye(4)
    right_of_left[0, 3] = settings.baseline_m
    counts = frame_counts(params["frames"])
    demos = []
    with staged_folder(out) as tmp, tqdm(total=sum(counts), desc=f"demos {spec.name}", unit="frame",
                                         disable=not progress) as bar:
        for k, n in enumerate(counts):
            u = np.linspace(0.0, 1.0, n)
            phase = u + WARPS[k % len(WARPS)] * np.sin(2 * np.pi * u) / (2 * np.pi)
            noise = _smooth_noise(rng, n, np.repeat(settings.path_noise, 3))
            moving = object_path(spec.keyframes, phase) @ g.se3_exp(noise)
            g_wr = base_pose(VIEW_AZIMUTHS_DEG[k % len(VIEW_AZIMUTHS_DEG)] + rng.uniform(-5, 5))
            loc = np.repeat(settings.localization_noise, 3) * rng.standard_normal(6)
            g_wc = g_wr @ g_rc
            poses = np.empty((n, 1 + len(spec.static_poses), 4, 4))
            poses[:, 0] = moving
            if spec.static_poses:
                poses[:, 1:] = np.asarray(spec.static_poses)
            folder = tmp / f"demo_{k}"
            folder.mkdir()
            arrays = {name: np.lib.format.open_memmap(folder / f"{name}.npy", mode="w+", dtype=dt, shape=shape)
                      for name, dt, shape in (("left", np.uint8, (n, h, w, 3)), ("right", np.uint8, (n, h, w, 3)),
                                              ("depth", np.float32, (n, h, w)), ("mask", np.uint16, (n, h, w)))}
            for t in range(n):
                scene = _scene(table, meshes, poses[t], K, settings.size, g_wc)
                left, right = scene.render_stereo(g_wc, settings.baseline_m)
                arrays["left"][t], arrays["right"][t], arrays["mask"][t] = left.rgb, right.rgb, left.mask
                arrays["depth"][t] = sensor.apply(left.depth, left.mask, seed=settings.seed * 1000 + k, frame=t)
                bar.update(1)
            np.save(folder / "object_poses.npy", poses)
            np.save(folder / "phase.npy", phase)
            _previews(folder, arrays)
            for a in arrays.values():
                a.flush()
            del arrays
            demos.append({"folder": f"demo_{k}", "frames": n, "speed": SPEEDS[k % len(SPEEDS)], "warp": WARPS[k % len(WARPS)],
                          "g_wr": g_wr.tolist(), "g_wr_measured": (g_wr @ g.se3_exp(loc)).tolist(), "g_rc": g_rc.tolist(),
                          "duration_s": n / settings.fps})
        meta = {"format_version": FORMAT_VERSION, **params, "description": spec.description, "K": K.tolist(),
                "right_of_left": right_of_left.tolist(),
                "objects": [{"name": name, "id": i + 2, "moving": i == 0} for i, (name, _) in enumerate(spec.objects)],
                "table_id": 1, "demos": demos,
                "conventions": "poses are 4×4 rigid transforms; wTo maps object to world coordinates; g_wc = g_wr·g_rc "
                               "(OpenCV camera frame); depth along the left camera's optical axis, NaN where lost"}
        (tmp / META).write_text(json.dumps(meta, indent=2))
    return load_demos(out)


def _scene(table, meshes: list, poses: np.ndarray, K: np.ndarray, size, g_wc: np.ndarray) -> MeshScene:
    return obj.tabletop(list(zip(meshes, poses)), K, size, g.matrix_to_pose(g_wc), table_mesh=table)


def _previews(folder: Path, arrays: dict) -> None:
    """``montage.png`` (8 frames: left view over depth and mask) and ``preview.gif`` (every
    3rd frame, left view beside the depth) for people to look at."""
    import cv2
    from PIL import Image

    n = len(arrays["left"])

    def panel(t: int) -> np.ndarray:
        d = np.asarray(arrays["depth"][t], np.float64)
        lo, hi = (np.nanmin(d), np.nanmax(d)) if np.isfinite(d).any() else (0.0, 1.0)
        grey = np.where(np.isfinite(d), 255 * (1 - (d - lo) / max(hi - lo, 1e-9)), 0).astype(np.uint8)
        depth = cv2.applyColorMap(grey, cv2.COLORMAP_VIRIDIS)[..., ::-1]
        depth[~np.isfinite(d)] = 0
        return np.concatenate([arrays["left"][t], depth], 1)

    picks = np.linspace(0, n - 1, min(8, n)).round().astype(int)
    rows = [np.concatenate([panel(t), _mask_colours(arrays["mask"][t])], 1) for t in picks]
    sheet = np.concatenate([np.pad(r, ((2, 2), (0, 0), (0, 0)), constant_values=255) for r in rows], 0)
    if not cv2.imwrite(str(folder / "montage.png"), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise OSError(f"cannot write {folder / 'montage.png'}")
    frames = [Image.fromarray(panel(t)) for t in range(0, n, 3)]
    frames[0].save(folder / "preview.gif", save_all=True, append_images=frames[1:], duration=100, loop=0)


def _mask_colours(mask: np.ndarray) -> np.ndarray:
    palette = np.array([[0, 0, 0], [90, 90, 90], [230, 80, 40], [40, 160, 230], [240, 200, 40], [120, 220, 90]], np.uint8)
    return palette[np.minimum(np.asarray(mask), len(palette) - 1)]


@dataclass
class Demo:
    """One demonstration, memory-mapped: ``left``, ``right`` (N×H×W×3), ``depth``, ``mask``
    (N×H×W), ground truth ``object_poses`` (N×M×4×4) and ``phase`` (N), and its entry of
    ``demos.json``."""

    left: np.ndarray
    right: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    object_poses: np.ndarray
    phase: np.ndarray
    info: dict

    @property
    def g_wc(self) -> np.ndarray:
        """The left camera's world pose ``g_wr·g_rc`` (seed 002 eq. 10)."""
        return np.asarray(self.info["g_wr"]) @ np.asarray(self.info["g_rc"])


@dataclass
class Demonstrations:
    """A loaded demonstrations folder: ``meta`` (``demos.json``) and its :class:`Demo` list."""

    root: Path
    meta: dict
    demos: list

    @property
    def K(self) -> np.ndarray:
        return np.asarray(self.meta["K"])

    @functools.cached_property
    def _meshes(self) -> tuple:
        """The table and the task's meshes, built once (their textures take a while)."""
        return obj.table(), TASKS[self.meta["task"]].meshes()

    def object_mesh(self, index: int = 0):
        """The ``_core.Mesh`` of object ``index`` (``objects`` order, the manipulated one first), built once."""
        return self._meshes[1][index]

    def scene(self, demo: int, frame: int) -> MeshScene:
        """The scene of ``frame`` of ``demo`` with its ground-truth object poses (renders it again)."""
        d = self.demos[demo]
        return self.scene_at(d.object_poses[frame], d.g_wc)

    def scene_at(self, poses: np.ndarray, g_wc: np.ndarray) -> MeshScene:
        """The task's scene with its objects at ``poses`` (``M×4×4`` ``wTo``, in ``objects`` order),
        its reference camera at ``g_wc``."""
        table, meshes = self._meshes
        return _scene(table, meshes, poses, self.K, tuple(self.meta["size"]), g_wc)


def load_demos(root: str | os.PathLike) -> Demonstrations:
    """Opens a folder written by :func:`generate_demos`, checking its version and array shapes."""
    root = Path(root)
    meta = read_json(root / META, f"{root} holds no demonstrations ({META} missing)")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{root}: demonstrations format_version {meta.get('format_version')!r} is not supported "
                         f"(expected {FORMAT_VERSION})")
    h, w = meta["size"]
    demos = []
    for info in meta["demos"]:
        folder = root / info["folder"]
        arrays = {name: np.load(folder / f"{name}.npy", mmap_mode="r") for name in ("left", "right", "depth", "mask", "object_poses", "phase")}
        n = info["frames"]
        want = {"left": (n, h, w, 3), "right": (n, h, w, 3), "depth": (n, h, w), "mask": (n, h, w),
                "object_poses": (n, len(meta["objects"]), 4, 4), "phase": (n,)}
        for name, shape in want.items():
            if arrays[name].shape != shape:
                raise ValueError(f"{folder / name}.npy has shape {arrays[name].shape}, expected {shape}")
        demos.append(Demo(**arrays, info=info))
    return Demonstrations(root, meta, demos)


__all__ = ["TASKS", "Task", "DemoSettings", "generate_demos", "load_demos", "Demonstrations", "Demo", "object_path",
           "frame_counts", "camera_matrix", "head_camera", "base_pose"]
