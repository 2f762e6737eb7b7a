"""Pose pairs rendered on the fly (issue 11): deterministic per seed, labelled by the label law."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fusionservo import geometry as g
from fusionservo.data.fresh_pairs import FreshPairs
from fusionservo.data.sampler import PoseSampler
from fusionservo.data.scene import Scene


@pytest.fixture(scope="module")
def scene():
    return Scene.load("builtin:coffee", 40)


def test_same_seed_same_pairs_other_epoch_other_pairs(scene):
    a = FreshPairs(scene, PoseSampler(), 10, seed=3, epoch=0, lam=0.25, chunk=4)
    b = FreshPairs(scene, PoseSampler(), 10, seed=3, epoch=0, lam=0.25, chunk=4)
    c = FreshPairs(scene, PoseSampler(), 10, seed=3, epoch=1, lam=0.25, chunk=4)
    for k in (0, 5, 9):
        assert torch.equal(a[k][0], b[k][0]) and torch.equal(a[k][1], b[k][1])
    assert not np.allclose(a.labels, c.labels)


def test_pairs_are_the_renderer_views_with_label_law_labels(scene):
    data = FreshPairs(scene, PoseSampler(), 6, seed=0, epoch=0, lam=0.5, chunk=4)
    for k in (0, 4, 5):
        x, y = data[k]
        assert x.shape == (6, 40, 40) and x.dtype == torch.float32
        desired, current = scene.render(data.desired[k]), scene.render(data.current[k])
        np.testing.assert_array_equal((x[:3] * 255).round().byte().numpy(), desired.transpose(2, 0, 1))
        np.testing.assert_array_equal((x[3:] * 255).round().byte().numpy(), current.transpose(2, 0, 1))
        np.testing.assert_allclose(y.numpy(), g.label_velocity(data.current[k], data.desired[k], 0.5), rtol=1e-5, atol=1e-7)


def test_input_size_resizes_as_the_network_does(scene):
    from fusionservo.models import build

    full = FreshPairs(scene, PoseSampler(), 5, seed=4, epoch=0, lam=0.25, chunk=3)
    small = FreshPairs(scene, PoseSampler(), 5, seed=4, epoch=0, lam=0.25, chunk=3, input_size=32)
    net = build("ribeiro", 6, input_size=32).eval()
    for k in (0, 3, 4):
        assert small[k][0].shape == (6, 32, 32)
        with torch.no_grad():
            assert torch.equal(net(small[k][0][None]), net(full[k][0][None]))
    same = FreshPairs(scene, PoseSampler(), 5, seed=4, epoch=0, lam=0.25, chunk=3, input_size=40)
    assert torch.equal(same[2][0], full[2][0])
    with pytest.raises(ValueError, match="input_size must be an integer"):
        FreshPairs(scene, PoseSampler(), 4, 0, 0, 0.25, input_size=0)


def test_zero_scale_gives_identical_views_and_zero_labels(scene):
    data = FreshPairs(scene, PoseSampler(), 4, seed=1, epoch=0, lam=0.25, scales=[0.0])
    np.testing.assert_allclose(data.labels, 0.0, atol=1e-7)
    x, _ = data[2]
    assert torch.equal(x[:3], x[3:])


def test_scales_set_the_displacement(scene):
    small = FreshPairs(scene, PoseSampler(), 200, seed=2, epoch=0, lam=0.25, scales=[0.1])
    large = FreshPairs(scene, PoseSampler(), 200, seed=2, epoch=0, lam=0.25, scales=[2.0])
    ratio = np.linalg.norm(large.labels, axis=1).mean() / np.linalg.norm(small.labels, axis=1).mean()
    assert 15 < ratio < 25


def test_bad_arguments_raise(scene):
    with pytest.raises(ValueError, match="scales"):
        FreshPairs(scene, PoseSampler(), 4, 0, 0, 0.25, scales=[-1.0])
    with pytest.raises(ValueError, match="n and chunk"):
        FreshPairs(scene, PoseSampler(), 0, 0, 0, 0.25)
    with pytest.raises(IndexError):
        FreshPairs(scene, PoseSampler(), 3, 0, 0, 0.25)[3]


def test_training_on_fresh_pairs_is_deterministic_and_runs_in_bf16(tmp_path):
    import json

    from fusionservo.learn.train import train
    from test_learning_fixtures import make_dataset

    ds = make_dataset(tmp_path / "ds", n=8, size=32)
    base = {"data": ds.root, "preset": "cpu", "arch": "ribeiro", "input_size": 32, "batch_size": 8, "epochs": 1,
            "train_pairs_per_epoch": 16, "val_pairs": 8, "train_source": "fresh", "progress": False}
    runs = [train({**base, "out": tmp_path / f"run{i}"}) for i in range(2)]
    a, b = (torch.load(r / "best.pt", weights_only=True)["model"] for r in runs)
    assert all(torch.equal(a[k], b[k]) for k in a)
    meta = json.loads((runs[0] / "config.json").read_text())
    assert "fresh" in meta["seeds"]["training pairs of each epoch"]
    bf = train({**base, "out": tmp_path / "bf16", "amp": "bf16", "channels_last": "on"})
    meta = json.loads((bf / "config.json").read_text())
    assert meta["amp"] == "bfloat16" and meta["channels_last"] is True
    loss = float((bf / "metrics.csv").read_text().splitlines()[1].split(",")[1])
    assert np.isfinite(loss)
    with pytest.raises(ValueError, match="train_pairs_per_epoch"):
        train({**base, "out": tmp_path / "bad", "train_pairs_per_epoch": None})
    multi = train({**base, "out": tmp_path / "multi", "fresh_scenes": ["builtin:astronaut", "builtin:chelsea"]})
    assert json.loads((multi / "config.json").read_text())["config"]["fresh_scenes"] == ["builtin:astronaut", "builtin:chelsea"]
    with pytest.raises(ValueError, match="fresh_scenes must be a non-empty list"):
        train({**base, "out": tmp_path / "bad", "fresh_scenes": "builtin:astronaut"})


def test_several_scenes_mix_in_every_chunk():
    a, b = Scene.load("builtin:coffee", 40), Scene.load("builtin:astronaut", 40)
    data = FreshPairs([a, b], PoseSampler(), 8, seed=0, epoch=0, lam=0.25, chunk=3)
    assert data.scene_of.tolist() == [0, 1, 0, 1, 0, 1, 0, 1]
    for k in (1, 2, 4, 7):
        scene = (a, b)[data.scene_of[k]]
        x = (data[k][0] * 255).round().byte().numpy()
        np.testing.assert_array_equal(x[:3], scene.render(data.desired[k]).transpose(2, 0, 1))
        np.testing.assert_array_equal(x[3:6], scene.render(data.current[k]).transpose(2, 0, 1))
    with pytest.raises(ValueError, match="one image size"):
        FreshPairs([a, Scene.load("builtin:coffee", 32)], PoseSampler(), 4, 0, 0, 0.25)
