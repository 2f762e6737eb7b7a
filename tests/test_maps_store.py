"""Map kinds, the per-image map cache beside a dataset and map channels in the torch dataset."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fusionservo.cli import main
from fusionservo.data.dataset import DatasetError, generate
from fusionservo.maps import KINDS, MapSpec, compute_maps, load_maps
from fusionservo.maps.moments import moment_maps
from fusionservo.maps.points import point_maps
from fusionservo.maps.segmentation import segmentation_map
from fusionservo.data.scene import Scene
from fusionservo.data.torch_data import PairDataset


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("d") / "ds", Scene.load("builtin:coffee", 64), n=8, split="image", progress=False)


@pytest.mark.parametrize("kind", KINDS)
def test_every_kind_is_cached_per_image(ds, kind):
    stored = compute_maps(ds, MapSpec(kind), progress=False)
    c = 3 if kind.startswith("moments") else 1
    assert stored.maps.shape == (8, c, 64, 64) and stored.maps.dtype == np.uint8
    meta = json.loads((ds.root / "maps" / kind / "maps.json").read_text())
    assert meta["kind"] == kind and meta["channels"] == c and meta["n_images"] == 8
    # The cache holds exactly what the map functions give for each image.
    im = np.asarray(ds.images[:2])
    if kind in ("surf", "brisk", "orb", "sift", "akaze"):
        np.testing.assert_array_equal(stored.maps[:2, 0], point_maps(im, kind))
    elif kind.startswith("seg"):
        variant = {"seg": "region", "seg-binary": "binary", "seg-dilate": "dilate", "seg-erode": "erode"}[kind]
        np.testing.assert_array_equal(stored.maps[1, 0], segmentation_map(im[1], variant=variant))
    else:
        raw = moment_maps(im[1], kind=kind.split("-")[1])
        np.testing.assert_array_equal(stored.maps[1], stored.normalization().apply(raw))
        np.testing.assert_array_equal(stored.compute(im[1:2])[0], stored.maps[1])


def test_moment_normalization_uses_training_images_only(ds):
    stored = compute_maps(ds, MapSpec("moments-tahri", {"grid": (4, 4)}), overwrite=True, progress=False)
    train = np.unique(ds.pairs("train"))
    raws = np.stack([moment_maps(ds.images[i], kind="tahri", grid=(4, 4)) for i in train])
    norm = stored.normalization()
    np.testing.assert_allclose(norm.minimum, raws.min(axis=(0, 2, 3)))
    np.testing.assert_allclose(norm.maximum, raws.max(axis=(0, 2, 3)))


def test_recompute_is_idempotent_and_guards_other_parameters(ds):
    a = compute_maps(ds, MapSpec("surf"), progress=False)
    stamp = (a.folder / "maps.npy").stat().st_mtime_ns
    compute_maps(ds, MapSpec("surf"), progress=False)
    assert (a.folder / "maps.npy").stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match="other parameters"):
        compute_maps(ds, MapSpec("surf", {"hessian_threshold": 500.0}), progress=False)
    b = compute_maps(ds, MapSpec("surf", {"hessian_threshold": 500.0}), overwrite=True, progress=False)
    assert b.maps.sum() < a.maps.sum()
    compute_maps(ds, MapSpec("surf"), overwrite=True, progress=False)


def test_pair_dataset_assembles_map_channels_in_order(ds):
    compute_maps(ds, MapSpec("surf"), progress=False)
    compute_maps(ds, MapSpec("seg"), progress=False)
    td = PairDataset(ds, "train", maps=["seg", "surf"])
    assert td.channels == 10
    x, _ = td[2]
    desired, current = ds.pairs("train")[2]
    seg, surf = load_maps(ds, "seg").maps, load_maps(ds, "surf").maps
    expected = np.concatenate([ds.images[desired].transpose(2, 0, 1), ds.images[current].transpose(2, 0, 1),
                               seg[desired], surf[desired], seg[current], surf[current]]) / 255.0
    np.testing.assert_allclose(x.numpy(), expected, atol=1e-7)


def test_bad_input(ds, tmp_path):
    with pytest.raises(ValueError, match="unknown map kind 'harris'"):
        MapSpec("harris")
    with pytest.raises(ValueError, match="takes parameters"):
        MapSpec("seg", {"f_s": 3})
    bare = generate(tmp_path / "bare", Scene.load("builtin:coffee", 32), n=4, progress=False)
    with pytest.raises(DatasetError, match="maps 'surf' are not computed"):
        load_maps(bare, "surf")
    with pytest.raises(DatasetError, match="not a dataset"):
        compute_maps(tmp_path / "nowhere", MapSpec("surf"), progress=False)
    with pytest.raises(ValueError, match="maps must be a list"):
        PairDataset(ds, "train", maps="surf")


def test_cli(ds, capsys):
    assert main(["maps", "--data", str(ds.root), "--kind", "moments-chaumette", "--grid", "3x4", "--overlap", "--quiet", "--overwrite"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["shape"] == [8, 3, 64, 64] and summary["params"]["grid"] == [3, 4] and summary["params"]["overlap"]
    assert main(["maps", "--data", str(ds.root), "--kind", "moments-tahri", "--grid", "3by4", "--quiet"]) == 2
    assert "--grid must be ROWSxCOLS" in capsys.readouterr().err
    assert main(["maps", "--data", str(ds.root), "--kind", "nope"]) == 2


def test_variants_of_one_kind_live_side_by_side(ds, capsys):
    coarse = compute_maps(ds, MapSpec("moments-tahri", {"grid": (2, 2)}), progress=False, variant="coarse")
    fine = compute_maps(ds, MapSpec("moments-tahri", {"grid": (4, 4), "overlap": True}), progress=False, variant="fine")
    assert coarse.folder.name == "moments-tahri@coarse" and fine.folder.name == "moments-tahri@fine"
    assert load_maps(ds, "moments-tahri@coarse").meta["params"]["grid"] == [2, 2]
    assert load_maps(ds, "moments-tahri@fine").spec == MapSpec("moments-tahri", {"grid": [4, 4], "overlap": True}).canonical()
    # Defaults spelled out or left implicit name the same maps: no conflict, no recomputation.
    stamp = (coarse.folder / "maps.npy").stat().st_mtime_ns
    same = compute_maps(ds, MapSpec("moments-tahri", {"grid": (2, 2), "overlap": False, "foreground": "dark"}),
                        progress=False, variant="coarse")
    assert same.meta["params"] == {"grid": [2, 2], "overlap": False, "foreground": "dark"}
    assert (same.folder / "maps.npy").stat().st_mtime_ns == stamp
    # Each variant keeps its own parameters and normalization: recomputing from them gives its maps.
    for stored in (coarse, fine):
        assert np.abs(stored.compute(ds.images[:3]).astype(int) - stored.maps[:3]).max() <= 1
    assert not np.array_equal(coarse.maps, fine.maps)
    td = PairDataset(ds, "train", maps=["moments-tahri@coarse", "moments-tahri@fine"])
    assert td.channels == 6 + 2 * 6
    with pytest.raises(DatasetError, match="--kind moments-tahri --variant nope"):
        load_maps(ds, "moments-tahri@nope")
    with pytest.raises(ValueError, match="map variant must be"):
        compute_maps(ds, MapSpec("surf"), progress=False, variant="a/b")
    with pytest.raises(ValueError, match="unknown map kind 'harris'"):
        load_maps(ds, "harris@x")
    assert main(["maps", "--data", str(ds.root), "--kind", "seg", "--variant", "v1", "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out)["name"] == "seg@v1"
