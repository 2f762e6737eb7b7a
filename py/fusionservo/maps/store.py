"""Maps cached beside a dataset: computed once per image (600 images, not 359,400 pairs).

Layout: ``DATASET/maps/NAME/maps.npy`` (uint8 ``N×C×H×W``, memory-mappable) and
``DATASET/maps/NAME/maps.json`` (``format_version``, ``name``, ``kind``, ``params``,
``channels``, ``n_images``, ``image_size``, and for moment kinds the ``normalization`` min/max
fitted on the training images). ``NAME`` is the kind (``surf``) or, to keep several parameter
sets of one kind side by side, ``KIND@VARIANT`` (``moments-chaumette@960-overlap``); training
configs name maps the same way. Written atomically like the dataset itself; recomputing with
the same parameters is a no-op, with other parameters an error unless ``overwrite``.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._folders import check_replaceable, clear_leftovers, output_lock
from .._io import SAFE_NAME, staged_folder
from ..data.dataset import Dataset, DatasetError, load
from .kinds import MapSpec
from .moments import MomentNormalization

FORMAT_VERSION = 1
CHUNK = 16


def map_name(kind: str, variant: str | None = None) -> str:
    """The stored name of ``kind``'s maps: ``kind``, or ``kind@variant``."""
    MapSpec(kind)
    if variant is None:
        return kind
    if not isinstance(variant, str) or not SAFE_NAME.match(variant):
        raise ValueError(f"map variant must be letters, digits and - _ . + (not first), got {variant!r}")
    return f"{kind}@{variant}"


def kind_of(name: str) -> str:
    """The map kind of a stored name ``KIND`` or ``KIND@VARIANT``, checked."""
    if not isinstance(name, str):
        raise ValueError(f"a map name must be a string KIND or KIND@VARIANT, got {name!r}")
    kind, _, variant = name.partition("@")
    map_name(kind, variant if "@" in name else None)
    return kind


@dataclass
class StoredMaps:
    """Maps of every image of a dataset, as stored on disk."""

    folder: Path
    meta: dict
    maps: np.ndarray  # N×C×H×W uint8, memory-mapped

    @property
    def spec(self) -> MapSpec:
        """The kind and parameters the maps were computed with."""
        return MapSpec(self.meta["kind"], self.meta["params"])

    def normalization(self) -> MomentNormalization | None:
        """The train-split min/max of moment kinds (``None`` for uint8 kinds)."""
        n = self.meta.get("normalization")
        return MomentNormalization.from_dict(n) if n else None

    def compute(self, images: np.ndarray) -> np.ndarray:
        """Maps ``(N, C, H, W)`` uint8 of new RGB images with the stored spec and normalization."""
        return finish(self.spec.compute(np.asarray(images)), self.normalization())


def finish(raw: np.ndarray, normalization: MomentNormalization | None) -> np.ndarray:
    """uint8 maps: uint8 kinds as they are, real-valued ones through ``normalization``."""
    if normalization is None:
        return raw.astype(np.uint8, copy=False)
    return np.stack([normalization.apply(m) for m in raw]) if len(raw) else raw.astype(np.uint8)


def folder(root: str | os.PathLike, name: str) -> Path:
    """Where the maps named ``name`` (``KIND`` or ``KIND@VARIANT``) of the dataset at ``root`` live."""
    return Path(root) / "maps" / name


def load_maps(dataset: Dataset | str | os.PathLike, name: str) -> StoredMaps:
    """Opens the stored maps named ``name`` (``KIND`` or ``KIND@VARIANT``), checking them against the dataset."""
    ds = dataset if isinstance(dataset, Dataset) else load(dataset)
    kind = kind_of(name)
    f = folder(ds.root, name)
    if not (f / "maps.json").is_file():
        how = f"--kind {kind}" + (f" --variant {name.partition('@')[2]} (with that variant's parameters)" if "@" in name else "")
        raise DatasetError(f"maps {name!r} are not computed for {ds.root}: run `fusionservo maps --data {ds.root} {how}`")
    meta = _read_meta(f)
    meta["name"] = name  # the folder asked for, even if it was copied or renamed
    if meta.get("kind") != kind:
        raise DatasetError(f"{f}/maps.json holds {meta.get('kind')!r} maps; the name {name!r} needs {kind!r} maps")
    if meta.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{f}/maps.json: format_version {meta.get('format_version')!r} is not supported (expected {FORMAT_VERSION})")
    try:
        maps = np.load(f / "maps.npy", mmap_mode="r")
    except (ValueError, OSError, EOFError) as e:
        raise DatasetError(f"{f / 'maps.npy'} is not a readable .npy file ({e}); recompute it with "
                           f"`fusionservo maps --data {ds.root} --kind {kind} --overwrite`") from None
    h, w = ds.image_size
    expected = (ds.n_images, meta.get("channels"), h, w)
    if maps.shape != expected or maps.dtype != np.uint8 or meta.get("n_images") != ds.n_images:
        raise DatasetError(f"{f}/maps.npy must be uint8 of shape {expected} to match the dataset, got {maps.dtype} {maps.shape}")
    return StoredMaps(f, meta, maps)


def _read_meta(f: Path) -> dict:
    try:
        meta = json.loads((f / "maps.json").read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{f / 'maps.json'} is not valid JSON ({e}); recompute the maps with --overwrite") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{f / 'maps.json'} must hold a JSON object, got a JSON {type(meta).__name__}; "
                           "recompute the maps with --overwrite")
    return meta


def _chunks(n: int) -> list[slice]:
    return [slice(a, min(a + CHUNK, n)) for a in range(0, n, CHUNK)]


def compute_maps(
    dataset: Dataset | str | os.PathLike,
    spec: MapSpec,
    overwrite: bool = False,
    progress: bool = True,
    workers: int | None = None,
    variant: str | None = None,
) -> StoredMaps:
    """Computes and stores the maps of every image of ``dataset`` (both cores, progress bar),
    under the name ``spec.kind``, or ``spec.kind@variant`` when ``variant`` is given."""
    ds = dataset if isinstance(dataset, Dataset) else load(dataset)
    name = map_name(spec.kind, variant)
    out = folder(ds.root, name)
    spec = spec.canonical()
    record = {"format_version": FORMAT_VERSION, "name": name, **spec.to_dict(), "channels": spec.channels,
              "n_images": ds.n_images, "image_size": list(ds.image_size)}
    with output_lock(out, "maps folder"):
        clear_leftovers(out)
        if (out / "maps.json").is_file() and not overwrite:
            existing = _read_meta(out)
            existing["name"] = name
            if existing.get("kind") == spec.kind:
                existing["params"] = MapSpec(spec.kind, existing.get("params") or {}).canonical().params
            if {k: existing.get(k) for k in record} == record:
                return load_maps(ds, name)
            raise ValueError(f"{out} holds {name!r} maps with other parameters ({existing.get('params')}); "
                             "pass overwrite=True (`fusionservo maps --overwrite`), or keep both under another variant name")
        if not (out / "maps.json").is_file():
            check_replaceable(out, "maps", overwrite, "maps folder")
        return _write(ds, spec, name, out, record, progress, workers)


def _write(ds: Dataset, spec: MapSpec, name: str, out: Path, record: dict, progress: bool,
           workers: int | None) -> StoredMaps:
    from tqdm import tqdm

    n, (h, w) = ds.n_images, ds.image_size
    with staged_folder(out) as tmp:
        dtype = np.float32 if spec.is_real_valued else np.uint8
        raw = np.lib.format.open_memmap(tmp / "raw.npy" if spec.is_real_valued else tmp / "maps.npy", mode="w+",
                                        dtype=dtype, shape=(n, spec.channels, h, w))
        # SURF is batched and parallel in Rust already; the others run a chunk per core.
        pool_size = 1 if spec.kind == "surf" else (workers or os.cpu_count() or 1)

        def work(s: slice) -> tuple[slice, np.ndarray]:
            return s, spec.compute(np.asarray(ds.images[s]))

        with ThreadPoolExecutor(pool_size) as pool, tqdm(total=n, desc=f"maps {name}", unit="img", disable=not progress) as bar:
            for s, m in pool.map(work, _chunks(n)):
                raw[s] = m
                bar.update(s.stop - s.start)
        raw.flush()
        if spec.is_real_valued:
            # Seed 001 eq. 10: min/max over the training images only, stored for inference.
            train_images = np.unique(ds.pairs("train"))
            norm = MomentNormalization.fit([raw[i].astype(np.float64) for i in train_images])
            maps = np.lib.format.open_memmap(tmp / "maps.npy", mode="w+", dtype=np.uint8, shape=raw.shape)
            for s in _chunks(n):
                maps[s] = finish(raw[s].astype(np.float64), norm)
            maps.flush()
            del maps, raw
            (tmp / "raw.npy").unlink()
            record["normalization"] = norm.to_dict()
        else:
            del raw
        (tmp / "maps.json").write_text(json.dumps(record, indent=2))
    return load_maps(ds, name)
