"""The synthetic dataset of seed 000 §3 (Algorithm 2) on disk: generate, load, validate.

Layout of a dataset folder ``DIR`` (format version 1):

- ``dataset.json`` — every parameter: ``format_version``, ``scene``, ``image_size`` ``[H, W]``,
  ``K``, ``plane`` (``normal_world``, ``distance_world``), ``reference_pose``, ``background``,
  ``sampler`` (σ, bounds, frame), ``seed``, ``lambda``, ``n_images``, ``files``, ``splits``;
- ``images.npy`` — ``uint8`` N×H×W×3, memory-mappable;
- ``poses.npy`` — ``float64`` N×6 world-frame camera poses ``(x, y, z, φ, θ, ψ)``;
- ``pairs_train.npy``, ``pairs_val.npy``, ``pairs_test.npy`` — ``int32`` M×2 ``(desired, current)``;
- ``reference.png`` and ``samples/*.png`` for people to look at.

``dataset.json`` also records ``digests``, the SHA-256 of every ``.npy`` file: a rerun with the
same parameters verifies them instead of trusting damaged files, and :func:`fingerprint` (kept
by every training run) tells one dataset from another regenerated in its place.

The folder is assembled under a hidden temporary name beside ``DIR`` and renamed into place
only when complete, so an interrupted run never leaves a dataset that loads; a rerun clears the
leftovers and starts again. The same parameters give byte-identical files.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import geometry as g
from .._folders import check_replaceable, clear_leftovers, output_lock
from .._io import sha256_file, staged_folder
from .pairs import SPLITS, split_pairs
from .sampler import PoseSampler
from .scene import DEFAULT_POSE, DEFAULT_SCENE, DEFAULT_SIZE, Scene, scene_from_description

FORMAT_VERSION = 1
META = "dataset.json"
FILES = {
    "images": "images.npy",
    "poses": "poses.npy",
    "reference": "reference.png",
    **{f"pairs_{s}": f"pairs_{s}.npy" for s in SPLITS},
}
N_SAMPLE_PNGS = 8
RENDER_CHUNK = 64
#: The arrays whose SHA-256 ``dataset.json`` records.
DIGESTED = ("images", "poses", *(f"pairs_{s}" for s in SPLITS))
#: Bytes the renderer holds per pixel of a scene beside the photograph (RGB, float k-means
#: features, a rendered chunk): the up-front memory check of :func:`check_resources`.
BYTES_PER_SCENE_PIXEL = 3 + 12 + 3 * RENDER_CHUNK
#: Bytes per ordered pair while the splits are drawn: two int32 indices, an int64 permutation, copies.
BYTES_PER_PAIR = 24


class DatasetError(ValueError):
    """A dataset folder that is missing, incomplete or inconsistent."""


def _write_png(path: Path, rgb: np.ndarray) -> None:
    import cv2

    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"cannot write {path}")


def _montage(images: np.ndarray, cols: int = 4) -> np.ndarray:
    n, h, w, _ = images.shape
    rows = -(-n // cols)
    sheet = np.full((rows * (h + 4) + 4, cols * (w + 4) + 4, 3), 255, np.uint8)
    for k, im in enumerate(images):
        r, c = divmod(k, cols)
        sheet[4 + r * (h + 4) : 4 + r * (h + 4) + h, 4 + c * (w + 4) : 4 + c * (w + 4) + w] = im
    return sheet


@dataclass
class Dataset:
    """A loaded dataset: parameters, memory-mapped images, poses and the pairs of each split."""

    root: Path
    meta: dict
    images: np.ndarray  # N×H×W×3 uint8 (memory-mapped)
    poses: np.ndarray  # N×6 float64

    @property
    def n_images(self) -> int:
        """Number of images N."""
        return int(self.meta["n_images"])

    @property
    def image_size(self) -> tuple[int, int]:
        """``(H, W)``."""
        return tuple(self.meta["image_size"])

    @property
    def lam(self) -> float:
        """Gain λ of the label law."""
        return float(self.meta["lambda"])

    def pairs(self, split: str) -> np.ndarray:
        """``(M, 2)`` int32 pairs ``(desired, current)`` of ``split``."""
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        return np.load(self.root / self.meta["files"][f"pairs_{split}"])

    def labels(self, pairs: np.ndarray, lam: float | None = None) -> np.ndarray:
        """Label twists ``(M, 6)`` of ``pairs``: the label law from the current to the desired pose."""
        pairs = np.asarray(pairs)
        return g.label_velocity(self.poses[pairs[:, 1]], self.poses[pairs[:, 0]], self.lam if lam is None else lam)

    def scene(self) -> Scene:
        """The scene the dataset was rendered from: a planar scene with its reference image read
        back from disk, or a mesh scene rebuilt from its spec (``meta["mesh"]``)."""
        import cv2

        if self.meta.get("mesh"):
            from .mesh_scene import scene_from_mesh_description

            return scene_from_mesh_description(self.meta)
        ref = cv2.cvtColor(cv2.imread(str(self.root / self.meta["files"]["reference"])), cv2.COLOR_BGR2RGB)
        return scene_from_description(ref, self.meta)


def _check_meta(meta: object, root: Path) -> None:
    path = root / META
    if not isinstance(meta, dict):
        raise DatasetError(f"{path} must hold a JSON object, got a JSON {type(meta).__name__}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{root}: format_version {meta.get('format_version')!r} is not supported (expected {FORMAT_VERSION})")
    missing = [k for k in ("scene", "image_size", "K", "plane", "reference_pose", "sampler", "seed", "lambda", "n_images", "files", "splits") if k not in meta]
    if missing:
        raise DatasetError(f"{path} lacks the keys {missing}")
    size, n = meta["image_size"], meta["n_images"]
    if not (isinstance(size, list) and len(size) == 2 and all(_is_int(v) and v >= 1 for v in size)):
        raise DatasetError(f"{path}: image_size must be [H, W] with integers ≥ 1, got {size!r}")
    if not (_is_int(n) and n >= 2):
        raise DatasetError(f"{path}: n_images must be an integer ≥ 2, got {n!r}")
    lam = meta["lambda"]
    if isinstance(lam, bool) or not isinstance(lam, (int, float)) or not (np.isfinite(lam) and lam > 0):
        raise DatasetError(f"{path}: lambda must be a finite number > 0, got {lam!r}")
    files = meta["files"]
    if not isinstance(files, dict) or any(k not in files for k in FILES):
        raise DatasetError(f"{path}: files must map each of {sorted(FILES)} to a file name, got {files!r}")
    for key in FILES:
        name = files[key]
        # A dataset names its own files only: no absolute paths, folders or `..` that would read elsewhere.
        if not isinstance(name, str) or not name or Path(name).name != name or name in (".", ".."):
            raise DatasetError(f"{path}: files[{key!r}] must be a plain file name inside the dataset folder, got {name!r}")
    pairs = meta["splits"].get("pairs") if isinstance(meta["splits"], dict) else None
    if not isinstance(pairs, dict) or any(not (_is_int(pairs.get(s)) and pairs[s] >= 0) for s in SPLITS):
        raise DatasetError(f"{path}: splits.pairs must give a pair count ≥ 0 for each of {SPLITS}, got {pairs!r}")


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def verify(ds: "Dataset") -> None:
    """Checks every array file against the digest ``dataset.json`` records (datasets written before
    digests were recorded have none to check); a mismatch is a ``DatasetError``."""
    for key, digest in ds.meta.get("digests", {}).items():
        name = ds.meta["files"].get(key)
        if name is None or sha256_file(ds.root / name) != digest:
            raise DatasetError(f"{ds.root / str(name)} does not match the SHA-256 recorded in {ds.root / META} "
                               "(damaged or modified); regenerate it with --overwrite")


def fingerprint(ds: "Dataset") -> str:
    """A hex digest that identifies the dataset's content: ``dataset.json`` (parameters and the
    arrays' digests) and the headers of its arrays, so a dataset regenerated in place differs."""
    h = hashlib.sha256((ds.root / META).read_bytes())
    for key in DIGESTED:
        with open(ds.root / ds.meta["files"][key], "rb") as f:
            h.update(f.read(128))  # the .npy header: magic, dtype, shape
    return h.hexdigest()


def check_resources(n: int, size: tuple[int, int] | int, out: str | os.PathLike | None = None) -> None:
    """Refuses up front a dataset this machine cannot make: the scene's buffers and the n(n−1)
    pairs in available memory, and (``out`` given) ``n`` views of ``size`` on the disk of ``out``."""
    h, w = (size, size) if isinstance(size, int) else size
    avail = _available_memory()
    for need, what in ((h * w * BYTES_PER_SCENE_PIXEL, f"--size {h}×{w} needs about {{:.1f}} GiB of memory to render"),
                       (int(n) * (int(n) - 1) * BYTES_PER_PAIR, f"--n {n} images make {int(n) * (int(n) - 1):,} pairs, "
                                                                 "about {:.1f} GiB of memory")):
        if avail is not None and need > avail:
            raise ValueError(what.format(need / 2**30) + f"; {avail / 2**30:.1f} GiB are available")
    if out is None:
        return
    need_disk = int(n) * h * w * 3
    parent = Path(out).absolute()
    while not parent.exists():
        parent = parent.parent
    free = shutil.disk_usage(parent).free
    if need_disk > free:
        raise ValueError(f"--n {n} images of {h}×{w} need {need_disk / 2**30:.1f} GiB on disk; {parent} has "
                         f"{free / 2**30:.1f} GiB free")


def _available_memory() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def load(root: str | os.PathLike) -> Dataset:
    """Opens the dataset at ``root``, checking version, files, shapes and dtypes."""
    root = Path(root)
    if not (root / META).is_file():
        raise DatasetError(f"{root} is not a dataset: {META} not found (generate one with `fusionservo generate`)")
    try:
        meta = json.loads((root / META).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{root / META} is not valid JSON: {e}") from None
    _check_meta(meta, root)
    n, (h, w) = int(meta["n_images"]), meta["image_size"]
    arrays = {}
    for key, shape, dtype in [("images", (n, h, w, 3), np.uint8), ("poses", (n, 6), np.float64)]:
        path = root / meta["files"][key]
        if not path.is_file():
            raise DatasetError(f"{root}: {meta['files'][key]} is missing")
        a = _load_npy(path)
        if a.shape != shape or a.dtype != dtype:
            raise DatasetError(f"{path} must be {np.dtype(dtype).name} of shape {shape}, got {a.dtype.name} of shape {a.shape}")
        arrays[key] = a
    poses = np.asarray(arrays["poses"])
    bad = np.flatnonzero(~np.isfinite(poses).all(axis=1))
    if len(bad):
        raise DatasetError(f"{root / meta['files']['poses']}: the pose of image {bad[0]} is not finite ({poses[bad[0]].tolist()})")
    for s in SPLITS:
        path = root / meta["files"][f"pairs_{s}"]
        if not path.is_file():
            raise DatasetError(f"{root}: {path.name} is missing")
        p = _load_npy(path)
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] != meta["splits"]["pairs"][s] or not np.issubdtype(p.dtype, np.integer):
            raise DatasetError(f"{path} must be int32 of shape ({meta['splits']['pairs'][s]}, 2), got {p.dtype.name} {p.shape}")
        out_of_range = np.flatnonzero(((p < 0) | (p >= n)).any(axis=1))
        if len(out_of_range):
            r = int(out_of_range[0])
            raise DatasetError(f"{path}: row {r} {np.asarray(p[r]).tolist()} names an image outside 0…{n - 1}")
    return Dataset(root, meta, arrays["images"], poses)


def _load_npy(path: Path) -> np.ndarray:
    try:
        return np.load(path, mmap_mode="r")
    except (ValueError, OSError, EOFError) as e:
        raise DatasetError(f"{path} is not a readable .npy file ({e}); regenerate the dataset with --overwrite") from None


def _parameters(scene: Scene, n: int, seed: int, lam: float, split: str, sampler: PoseSampler) -> dict:
    return {**scene.describe(), "sampler": sampler.to_dict(), "seed": int(seed), "lambda": float(lam),
            "n_images": int(n), "split_mode": split}


def generate(
    out: str | os.PathLike,
    scene: Scene | None = None,
    n: int = 600,
    seed: int = 0,
    lam: float = 0.25,
    split: str = "pair",
    sampler: PoseSampler | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> Dataset:
    """Renders ``n`` perturbed views of ``scene`` into the dataset folder ``out`` (Algorithm 2).

    Poses come from ``sampler`` with ``np.random.default_rng([seed, 0])`` and the split from
    ``default_rng([seed, 1])``. If ``out`` already holds a dataset with the same parameters it is
    returned as is; with other parameters it is an error unless ``overwrite``.
    """
    scene = scene or Scene.load(DEFAULT_SCENE, DEFAULT_SIZE, DEFAULT_POSE)
    sampler = sampler or PoseSampler()
    if int(n) != n or n < 2:
        raise ValueError(f"n must be an integer ≥ 2, got {n}")
    if not (np.isfinite(lam) and lam > 0):
        raise ValueError(f"lambda must be finite and > 0, got {lam}")
    out = Path(out)
    params = _parameters(scene, n, seed, lam, split, sampler)
    check_resources(int(n), scene.size)
    with output_lock(out):
        clear_leftovers(out)
        if check_replaceable(out, "dataset", overwrite):
            existing = json.loads((out / META).read_text())
            same = {k: existing.get(k) for k in params} == json.loads(json.dumps(params))
            if same and not overwrite:
                ds = load(out)
                verify(ds)
                return ds
            if not overwrite:
                raise ValueError(f"{out} already holds a dataset with other parameters; pass overwrite=True (--overwrite) to replace it")
        check_resources(int(n), scene.size, out)  # here: a verified rerun writes nothing
        return _write(out, scene, int(n), seed, split, sampler, params, progress)


def _write(out: Path, scene: Scene, n: int, seed: int, split: str, sampler: PoseSampler, params: dict,
           progress: bool) -> Dataset:
    # Draw everything before touching the disk: bad sampler bounds fail here, writing nothing.
    poses = sampler.sample(scene.reference_pose, int(n), np.random.default_rng([seed, 0]))
    splits = split_pairs(int(n), split, np.random.default_rng([seed, 1]))

    with staged_folder(out) as tmp:
        h, w = scene.size
        images = np.lib.format.open_memmap(tmp / FILES["images"], mode="w+", dtype=np.uint8, shape=(n, h, w, 3))
        from tqdm import tqdm

        with tqdm(total=n, desc="rendering", unit="img", disable=not progress) as bar:
            for a in range(0, n, RENDER_CHUNK):
                images[a : a + RENDER_CHUNK] = scene.render(poses[a : a + RENDER_CHUNK])
                bar.update(min(RENDER_CHUNK, n - a))
        images.flush()
        np.save(tmp / FILES["poses"], poses)
        for s in SPLITS:
            np.save(tmp / FILES[f"pairs_{s}"], splits[s])
        _write_png(tmp / FILES["reference"], scene.image)
        (tmp / "samples").mkdir()
        k = min(N_SAMPLE_PNGS, n)
        for i in range(k):
            _write_png(tmp / "samples" / f"view_{i:03d}.png", np.asarray(images[i]))
        _write_png(tmp / "samples" / "montage.png", _montage(np.concatenate([scene.image[None], np.asarray(images[: k - 1])])))
        del images
        meta = {
            "format_version": FORMAT_VERSION,
            **params,
            "files": dict(FILES),
            "splits": {"mode": split, "fractions": [0.70, 0.15, 0.15], "pairs": {s: int(len(splits[s])) for s in SPLITS},
                       "order": "(desired, current)"},
            "label_law": "fusionservo.geometry.label_velocity(current=poses[j], desired=poses[i], lambda)",
            "digests": {key: sha256_file(tmp / FILES[key]) for key in DIGESTED},
        }
        (tmp / META).write_text(json.dumps(meta, indent=2))
    return load(out)
