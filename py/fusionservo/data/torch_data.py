"""PyTorch view of a dataset: ``(input, label)`` pairs served lazily from the memory-mapped images.

The input tensor stacks, in the papers' channel order ``[I1, I2, A1…, A2…]``, the desired image
``I1`` and the current image ``I2`` (RGB each), then the maps of the desired image for every
requested kind, then those of the current image — ``6 + 2P`` channels for P map channels per
image, ``float32`` in [0, 1], channels first. Pair ``(i, j)`` is the triplet
``[I_desired, I_current, v]`` of seed 000 §4.1. Nothing but the pair indices and the labels is
held in memory; each DataLoader worker maps the image and map files itself.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset as TorchDataset

from .._io import positive
from .dataset import Dataset, load
from ..maps.stack import stack_input
from ..maps.store import load_maps


class PairDataset(TorchDataset):
    """The pairs of one split of a dataset, as ``(C×H×W float32 input, (6,) float32 label)``.

    ``lam`` (default: the dataset's λ) must be finite and > 0, and small enough that the labels fit
    float32 (the label tensors' type); otherwise ``ValueError``, as the CLI's ``--lambda``.
    """

    def __init__(self, dataset: Dataset | str | os.PathLike, split: str = "train", lam: float | None = None,
                 indices: np.ndarray | None = None, maps: Sequence[str] = ()):
        lam = None if lam is None else positive(lam, "lam")
        ds = dataset if isinstance(dataset, Dataset) else load(dataset)
        self.root = Path(ds.root)
        self.images_file = self.root / ds.meta["files"]["images"]
        self.split = split
        pairs = np.asarray(ds.pairs(split))
        if indices is not None:
            pairs = pairs[np.asarray(indices)]
        self.pairs = pairs
        labels = ds.labels(pairs, lam)
        with np.errstate(over="ignore"):
            self.labels = labels.astype(np.float32)
        if not np.isfinite(self.labels).all():
            raise ValueError(f"lam = {ds.lam if lam is None else lam} gives labels up to {np.abs(labels).max():.3g}, beyond float32; "
                             "expected a smaller gain")
        if isinstance(maps, str):
            raise ValueError(f"maps must be a list of map names (KIND or KIND@VARIANT), got the string {maps!r}")
        self.maps = tuple(maps)
        stored = [load_maps(ds, kind) for kind in self.maps]
        self.map_files = [m.folder / "maps.npy" for m in stored]
        self.map_channels = sum(m.meta["channels"] for m in stored)
        self.channels = 6 + 2 * self.map_channels
        self._images: np.ndarray | None = None
        self._maps: list[np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.pairs)

    def __getstate__(self) -> dict:
        # Workers reopen the memory map instead of receiving a pickled copy of every image.
        return {**self.__dict__, "_images": None, "_maps": None}

    def _open(self) -> tuple[np.ndarray, list[np.ndarray]]:
        if self._images is None or self._maps is None:
            self._images = np.load(self.images_file, mmap_mode="r")
            self._maps = [np.load(f, mmap_mode="r") for f in self.map_files]
        return self._images, self._maps

    def __getitem__(self, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        desired, current = self.pairs[k]
        images, maps = self._open()
        x = stack_input(images[desired], images[current], [m[desired] for m in maps], [m[current] for m in maps])
        return torch.from_numpy(x).float().div_(255.0), torch.from_numpy(self.labels[k])
