"""Tiny datasets for the learning tests, made by the real ``fusionservo.data.dataset.generate``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fusionservo.data.dataset import generate, load
from fusionservo.data.scene import Scene
from fusionservo.data.torch_data import PairDataset


def make_dataset(root: Path, n: int = 12, size: int = 48, seed: int = 0, split: str = "pair"):
    """A dataset of ``n`` rendered views of the coffee scene at ``size`` px in ``root``."""
    return generate(root, Scene.load("builtin:coffee", size), n=n, seed=seed, split=split, progress=False)


def test_fixture_dataset_loads_and_serves_pairs(tmp_path):
    ds = make_dataset(tmp_path / "ds", n=6, size=32)
    assert load(ds.root).n_images == 6 and ds.images.shape == (6, 32, 32, 3)
    assert len(ds.pairs("train")) + len(ds.pairs("val")) + len(ds.pairs("test")) == 30
    x, y = PairDataset(ds, "train")[0]
    assert x.shape == (6, 32, 32) and y.shape == (6,)
    # Views differ with the pose, so the networks have something to learn.
    assert np.abs(ds.images[0].astype(int) - ds.images[1].astype(int)).mean() > 1
