"""Scene, renderer, sampler and dataset of seed 000 §3 against OpenCV, statistics and their spec."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import torch

from fusionservo import _core
from fusionservo import geometry as g
from fusionservo.cli import main
from fusionservo.data.dataset import DatasetError, generate, load
from fusionservo.data.pairs import split_pairs
from fusionservo.data.sampler import PoseSampler
from fusionservo.data.scene import BUILTIN_SCENES, Scene
from fusionservo.data.torch_data import PairDataset


@pytest.fixture(scope="module")
def coffee() -> Scene:
    return Scene.load("builtin:coffee", 227)


def homography(scene: Scene, pose: np.ndarray) -> np.ndarray:
    """H from the reference view to the view at ``pose``, from CONVENTIONS' formulas in numpy."""
    w1, w2 = g.pose_to_matrix(scene.reference_pose), g.pose_to_matrix(pose)
    n1 = w1[:3, :3].T @ scene.plane_normal
    d1 = scene.plane_distance - scene.plane_normal @ w1[:3, 3]
    if d1 < 0:
        n1, d1 = -n1, -d1
    return g.plane_homography(scene.K, np.linalg.inv(w2) @ w1, n1, d1)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(float) - b.astype(float)) ** 2)
    return math.inf if mse == 0 else 10 * math.log10(255**2 / mse)


class TestRenderer:
    @pytest.mark.parametrize("name", ["coffee", "astronaut", "chelsea", "rocket"])
    def test_matches_opencv_warp_perspective(self, name):
        scene = Scene.load(f"builtin:{name}", 227)
        poses = PoseSampler().sample(scene.reference_pose, 12, np.random.default_rng(3))
        views = scene.render(poses)
        h, w = scene.size
        for pose, view in zip(poses, views):
            H = homography(scene, pose)
            ref = cv2.warpPerspective(scene.image, H, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                      borderValue=tuple(int(c) for c in scene.fill))
            # Pixels both define: the source point is inside the reference with a 1-px margin.
            u, v = np.meshgrid(np.arange(w), np.arange(h))
            src = np.linalg.inv(H) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
            sx, sy = src[0] / src[2], src[1] / src[2]
            inside = ((sx >= 1) & (sx <= w - 2) & (sy >= 1) & (sy <= h - 2)).reshape(h, w)
            assert inside.mean() > 0.5
            assert psnr(view[inside], ref[inside]) > 40
            # And every pixel with no source at all is the fill colour.
            outside = ((sx < -1) | (sx > w) | (sy < -1) | (sy > h)).reshape(h, w)
            assert (view[outside] == scene.fill).all()

    def test_identity_pose_reproduces_the_reference(self, coffee):
        np.testing.assert_array_equal(coffee.render(coffee.reference_pose), coffee.image)
        np.testing.assert_array_equal(coffee.render(g.pose_to_matrix(coffee.reference_pose)), coffee.image)

    def test_batch_shapes(self, coffee):
        poses = np.broadcast_to(coffee.reference_pose, (2, 3, 6))
        assert coffee.render(poses).shape == (2, 3, 227, 227, 3)

    def test_fill_is_the_dominant_kmeans_colour(self):
        rng = np.random.default_rng(0)
        colours = np.array([[200, 40, 30], [20, 180, 60], [30, 50, 220]], np.uint8)
        labels = rng.choice(3, size=64 * 64, p=[0.6, 0.25, 0.15])
        noisy = colours[labels].astype(int) + rng.integers(-3, 4, (64 * 64, 3))
        image = np.clip(noisy, 0, 255).astype(np.uint8).reshape(64, 64, 3)
        expected = np.round(noisy[labels == 0].mean(axis=0))
        np.testing.assert_allclose(_core.dominant_color(image, 3, 0, 50), expected, atol=1)
        scene = Scene.from_image("synthetic", image, np.array([[60.0, 0, 31.5], [0, 60, 31.5], [0, 0, 1]]), (0, 0, 0.75, math.pi, 0, 0))
        np.testing.assert_allclose(scene.fill, expected, atol=1)

    def test_fill_agrees_with_opencv_kmeans_on_a_photograph(self, coffee):
        pixels = coffee.image.reshape(-1, 3).astype(np.float32)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.1)
        cv2.setRNGSeed(0)
        _, labels, centres = cv2.kmeans(pixels, 3, None, crit, 5, cv2.KMEANS_PP_CENTERS)
        dominant = centres[np.bincount(labels.ravel()).argmax()]
        np.testing.assert_allclose(coffee.fill, dominant, atol=3)

    def test_builtin_scenes_all_load(self):
        for name in BUILTIN_SCENES:
            s = Scene.load(f"builtin:{name}", 32)
            assert s.image.shape == (32, 32, 3)


class TestSampler:
    def test_statistics(self):
        s = PoseSampler()
        d = s.perturbations(10_000, np.random.default_rng(1))
        np.testing.assert_allclose(d.std(axis=0), s.sigma, rtol=0.05)
        assert (np.abs(d.mean(axis=0)) < 4 * np.asarray(s.sigma) / 100).all()  # 4 standard errors

    def test_bounds_are_never_violated(self):
        s = PoseSampler(sigma=(0.05,) * 6, bounds=(0.04, 0.05, 0.06, 0.03, 0.02, 0.01))
        d = s.perturbations(10_000, np.random.default_rng(2))
        assert (np.abs(d) <= np.asarray(s.bounds)).all()

    def test_perturbation_is_in_the_reference_camera_frame(self):
        s = PoseSampler()
        ref = np.array([0.3, -0.2, 0.7, math.pi, 0.1, 0.5])
        d = s.perturbations(5, np.random.default_rng(4))
        poses = s.sample(ref, 5, np.random.default_rng(4))
        np.testing.assert_allclose(g.pose_to_matrix(poses), g.pose_to_matrix(ref) @ g.pose_to_matrix(d), atol=1e-12)

    def test_bounds_that_reject_everything(self):
        s = PoseSampler(sigma=(1.0,) * 6, bounds=(1e-9,) * 6, max_rejection_rounds=20)
        with pytest.raises(ValueError, match="reject almost every draw"):
            s.perturbations(10, np.random.default_rng(0))


def small(tmp_path, name="ds", **kw):
    kw.setdefault("n", 12)
    scene = kw.pop("scene", None) or Scene.load("builtin:coffee", 48)
    return generate(tmp_path / name, scene, progress=False, **kw)


class TestDataset:
    def test_layout_and_metadata(self, tmp_path):
        ds = small(tmp_path)
        meta = json.loads((tmp_path / "ds" / "dataset.json").read_text())
        for key in ("format_version", "scene", "image_size", "K", "plane", "reference_pose", "sampler", "seed",
                    "lambda", "n_images", "files", "splits"):
            assert key in meta
        assert meta["image_size"] == [48, 48] and meta["n_images"] == 12
        assert ds.images.shape == (12, 48, 48, 3) and ds.images.dtype == np.uint8
        assert ds.poses.shape == (12, 6) and ds.poses.dtype == np.float64
        assert (tmp_path / "ds" / "reference.png").is_file() and (tmp_path / "ds" / "samples" / "montage.png").is_file()
        np.testing.assert_array_equal(ds.images, ds.scene().render(ds.poses))

    def test_same_seed_same_bytes(self, tmp_path):
        a, b = small(tmp_path, "a", seed=5), small(tmp_path, "b", seed=5)
        for f in sorted(p.relative_to(a.root) for p in a.root.rglob("*") if p.is_file()):
            assert (a.root / f).read_bytes() == (b.root / f).read_bytes(), f
        c = small(tmp_path, "c", seed=6)
        assert (a.root / "poses.npy").read_bytes() != (c.root / "poses.npy").read_bytes()

    def test_pair_counts_and_splits(self, tmp_path):
        ds = small(tmp_path, n=20)
        pairs = {s: ds.pairs(s) for s in ("train", "val", "test")}
        assert sum(len(p) for p in pairs.values()) == 20 * 19
        assert [len(pairs[s]) for s in ("train", "val", "test")] == [266, 57, 57]
        every = np.concatenate(list(pairs.values()))
        assert len({tuple(p) for p in every}) == 380 and (every[:, 0] != every[:, 1]).all()

    def test_paper_sized_split_counts(self):
        sp = split_pairs(600, "pair", np.random.default_rng(0))
        assert {k: len(v) for k, v in sp.items()} == {"train": 251_580, "val": 53_910, "test": 53_910}

    def test_image_disjoint_split(self, tmp_path):
        ds = small(tmp_path, n=20, split="image")
        used = [set(ds.pairs(s).ravel()) for s in ("train", "val", "test")]
        assert not (used[0] & used[1] or used[0] & used[2] or used[1] & used[2])
        assert [len(u) for u in used] == [14, 3, 3]
        assert len(ds.pairs("train")) == 14 * 13 and ds.meta["splits"]["mode"] == "image"

    def test_labels_are_the_label_law(self, tmp_path):
        ds = small(tmp_path, lam=0.4)
        p = ds.pairs("test")
        expected = g.label_velocity(ds.poses[p[:, 1]], ds.poses[p[:, 0]], 0.4)
        np.testing.assert_array_equal(ds.labels(p), expected)

    def test_rerun_with_same_parameters_is_a_no_op(self, tmp_path):
        a = small(tmp_path)
        stamp = (a.root / "images.npy").stat().st_mtime_ns
        small(tmp_path)
        assert (a.root / "images.npy").stat().st_mtime_ns == stamp
        with pytest.raises(ValueError, match="other parameters"):
            small(tmp_path, seed=9)
        assert load(small(tmp_path, seed=9, overwrite=True).root).meta["seed"] == 9

    def test_interrupted_run_leaves_nothing_that_loads(self, tmp_path, monkeypatch):
        scene = Scene.load("builtin:coffee", 48)
        calls = {"n": 0}
        real = Scene.render

        def flaky(self, poses):
            calls["n"] += 1
            if calls["n"] == 2:
                raise KeyboardInterrupt
            return real(self, poses)

        monkeypatch.setattr(Scene, "render", flaky)
        monkeypatch.setattr("fusionservo.data.dataset.RENDER_CHUNK", 4)
        with pytest.raises(KeyboardInterrupt):
            generate(tmp_path / "ds", scene, n=12, progress=False)
        assert list(tmp_path.iterdir()) == []
        # A run killed outright leaves a hidden partial folder: it never loads, a rerun clears it.
        (tmp_path / ".ds.partial-deadbeef").mkdir()
        with pytest.raises(DatasetError, match="not a dataset"):
            load(tmp_path / "ds")
        monkeypatch.setattr(Scene, "render", real)
        generate(tmp_path / "ds", scene, n=12, progress=False)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]

    def test_load_validates(self, tmp_path):
        ds = small(tmp_path)
        meta = json.loads((ds.root / "dataset.json").read_text())
        (ds.root / "dataset.json").write_text(json.dumps({**meta, "format_version": 99}))
        with pytest.raises(DatasetError, match="format_version 99"):
            load(ds.root)
        (ds.root / "dataset.json").write_text(json.dumps(meta))
        np.save(ds.root / "poses.npy", np.zeros((12, 5)))
        with pytest.raises(DatasetError, match=r"poses.npy must be float64 of shape \(12, 6\)"):
            load(ds.root)
        (ds.root / "poses.npy").unlink()
        with pytest.raises(DatasetError, match="poses.npy is missing"):
            load(ds.root)


class TestBadInput:
    def test_missing_file(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="scene image not found"):
            Scene.load(str(tmp_path / "nope.png"))

    def test_grayscale_and_rgba_files(self, tmp_path):
        cv2.imwrite(str(tmp_path / "g.png"), np.zeros((20, 20), np.uint8))
        cv2.imwrite(str(tmp_path / "a.png"), np.zeros((20, 20, 4), np.uint8))
        with pytest.raises(ValueError, match="must be RGB.*grayscale"):
            Scene.load(str(tmp_path / "g.png"))
        with pytest.raises(ValueError, match="RGBA"):
            Scene.load(str(tmp_path / "a.png"))

    @pytest.mark.parametrize("size", [0, -3, 4])
    def test_bad_size(self, size):
        with pytest.raises(ValueError, match="image size must be integers ≥ 8"):
            Scene.load("builtin:coffee", size)

    def test_nan_pose(self):
        with pytest.raises(ValueError, match="pose must be finite"):
            Scene.load("builtin:coffee", 32, (0, 0, math.nan, math.pi, 0, 0))

    def test_camera_not_looking_at_the_plane(self):
        with pytest.raises(ValueError, match="does not look at the plane"):
            Scene.load("builtin:coffee", 32, (0, 0, 0.75, 0, 0, 0))

    def test_unknown_builtin(self):
        with pytest.raises(ValueError, match="unknown built-in scene 'nope'"):
            Scene.load("builtin:nope")

    def test_bad_input_writes_nothing(self, tmp_path):
        scene = Scene.load("builtin:coffee", 32)
        with pytest.raises(ValueError, match="reject almost every draw"):
            generate(tmp_path / "ds", scene, n=10, sampler=PoseSampler((1.0,) * 6, (1e-9,) * 6, 10), progress=False)
        with pytest.raises(ValueError, match="split must be one of"):
            generate(tmp_path / "ds", scene, n=10, split="bogus", progress=False)
        assert list(tmp_path.iterdir()) == []


class TestTorchDataset:
    def test_items_in_channel_order(self, tmp_path):
        ds = small(tmp_path)
        td = PairDataset(ds, "train")
        assert len(td) == len(ds.pairs("train"))
        x, y = td[3]
        desired, current = ds.pairs("train")[3]
        assert x.shape == (6, 48, 48) and x.dtype == torch.float32
        np.testing.assert_allclose(x[:3].numpy(), ds.images[desired].transpose(2, 0, 1) / 255.0, atol=1e-7)
        np.testing.assert_allclose(x[3:].numpy(), ds.images[current].transpose(2, 0, 1) / 255.0, atol=1e-7)
        np.testing.assert_allclose(y.numpy(), ds.labels(ds.pairs("train")[3:4])[0], rtol=1e-6)

    def test_dataloader_with_workers(self, tmp_path):
        ds = small(tmp_path)
        loader = torch.utils.data.DataLoader(PairDataset(ds.root, "val"), batch_size=5, num_workers=2)
        xs, ys = zip(*loader)
        assert sum(len(y) for y in ys) == len(ds.pairs("val")) and xs[0].shape[1:] == (6, 48, 48)


class TestCli:
    def test_generate_prints_a_json_summary(self, tmp_path, capsys):
        assert main(["generate", "--scene", "builtin:chelsea", "--n", "10", "--size", "40", "--quiet",
                     "--out", str(tmp_path / "ds")]) == 0
        summary = json.loads(capsys.readouterr().out)
        assert summary["n_images"] == 10 and summary["splits"]["pairs"]["train"] == 63
        assert load(tmp_path / "ds").meta["scene"] == "builtin:chelsea"

    @pytest.mark.parametrize("args, message", [
        (["--scene", "missing.png"], "scene image not found"),
        (["--size", "0"], "image size"),
        (["--bound-r", "0.0000001", "--bound-xy", "1e-9", "--bound-z", "1e-9"], "reject almost every draw"),
        (["--lambda", "-1"], "lambda must be finite and > 0"),
    ])
    def test_bad_input_exits_2_with_one_line(self, tmp_path, capsys, args, message):
        assert main(["generate", "--n", "6", "--size", "32", "--quiet", "--out", str(tmp_path / "ds"), *args]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1
        assert not (tmp_path / "ds").exists()
