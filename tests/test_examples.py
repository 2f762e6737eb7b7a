"""Every script under examples/ (the code the documentation shows) runs, on tiny sizes."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TINY = {"size": 48, "n_images": 12, "episodes": 1, "steps": 8}


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def quickstart(tmp_path_factory):
    out = tmp_path_factory.mktemp("quickstart")
    return out, load("quickstart").main(out=str(out), epochs=1, pairs=32, input_size=32, **TINY)


def test_every_example_is_tested():
    tested = {"quickstart", "own_photo", "own_rgbd", "train_on_gpu"}
    assert {p.stem for p in EXAMPLES.glob("*.py")} == tested


def test_quickstart_generates_trains_exports_and_servos(quickstart):
    out, report = quickstart
    assert set(report["aggregate"]) == {"pbvs", "policy"}
    assert (out / "run" / "export" / "model.onnx").is_file() and (out / "data" / "dataset.json").is_file()
    assert report["aggregate"]["policy"]["episodes"] == 1


def test_own_photo(tmp_path):
    import cv2
    import skimage.data

    photo = tmp_path / "photo.jpg"
    cv2.imwrite(str(photo), cv2.cvtColor(skimage.data.chelsea(), cv2.COLOR_RGB2BGR))
    report = load("own_photo").main(str(photo), out=str(tmp_path / "out"), **TINY)
    assert set(report["aggregate"]) == {"pbvs", "photometric"}
    assert (tmp_path / "out" / "data" / "maps" / "surf" / "maps.npy").is_file()


def test_own_rgbd_capture(tmp_path):
    """A capture made here: a textured plane 0.8 m away with a box 0.1 m in front of it."""
    import skimage.data

    example = load("own_rgbd")
    rgb = skimage.data.astronaut()[::4, ::4]
    h, w = rgb.shape[:2]
    depth = np.full((h, w), 0.8, np.float32)
    depth[h // 3: 2 * h // 3, w // 3: 2 * w // 3] = 0.7
    K = np.array([[100.0, 0, w / 2], [0, 100.0, h / 2], [0, 0, 1]])
    example.save_capture(tmp_path / "capture.npz", rgb, depth, K)
    report = example.main(str(tmp_path / "capture.npz"), out=str(tmp_path / "out"), **TINY)
    assert set(report["aggregate"]) == {"pbvs", "ibvs"}


def test_train_on_gpu_runs_on_what_is_there(quickstart, tmp_path):
    out, _ = quickstart
    run = load("train_on_gpu").main(str(out / "data"), out=str(tmp_path / "run"), epochs=1, train_pairs_per_epoch=16,
                                    input_size=32, batch_size=8, val_pairs=8, norm_pairs=8)
    assert json.loads((run / "config.json").read_text())["device"] in ("cpu", "cuda", "cuda:0")
