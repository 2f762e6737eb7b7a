"""Export to ONNX and TorchScript with parity against torch, and the policies loaded from them."""

from __future__ import annotations

import json
import re

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from fusionservo.data.dataset import load
from fusionservo.learn.export import export, export_module
from fusionservo.policy import sidecar_path
from fusionservo.maps import MapSpec, compute_maps, load_maps
from fusionservo.models import build
from fusionservo.policy import load_policy
from fusionservo.data.torch_data import PairDataset
from fusionservo.learn.run_folder import RunError, load_run
from fusionservo.learn.train import train
from test_learning_fixtures import make_dataset


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A no-fusion and a SURF-fused run on a dataset with more than 100 test pairs (27 images)."""
    root = tmp_path_factory.mktemp("export")
    ds = make_dataset(root / "ds", n=27, size=40)
    compute_maps(ds, MapSpec("surf"), progress=False)
    common = {"data": ds.root, "preset": "cpu", "arch": "ribeiro", "input_size": 32, "batch_size": 8,
              "train_pairs_per_epoch": 32, "val_pairs": 16, "epochs": 1, "progress": False}
    return {"none": train({**common, "out": root / "none"}), "surf": train({**common, "out": root / "surf", "maps": ["surf"]}),
            "data": ds.root}


def reference_inputs(run, n=100):
    """The first n test inputs of a run and the torch outputs on them."""
    meta, model = load_run(run)
    data = PairDataset(meta["config"]["data"], "test", indices=np.arange(n), maps=meta["config"]["maps"])
    x = torch.stack([data[i][0] for i in range(n)])
    with torch.no_grad():
        return x, model(x).numpy()


@pytest.mark.parametrize("kind", ["none", "surf"])
def test_onnx_export_has_dynamic_batch_and_matches_torch(runs, kind):
    path = export(runs[kind], "onnx")
    onnx.checker.check_model(onnx.load(str(path)))
    side = json.loads(sidecar_path(path).read_text())
    assert side["parity"]["n_inputs"] == 100 and side["parity"]["max_abs_diff"] < 1e-4
    assert side["maps"] == ([] if kind == "none" else ["surf"]) and side["in_channels"] == (6 if kind == "none" else 8)
    x, reference = reference_inputs(runs[kind])
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    for batch in (1, 7, 100):
        got = session.run(None, {"input": x[:batch].numpy()})[0]
        assert got.shape == (batch, 6)
        assert np.abs(got - reference[:batch]).max() < 1e-4


@pytest.mark.parametrize("arch,size", [("resnet18", 32), ("alexnet", 64), ("ribeiro", 32)])
@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
def test_every_arch_exports_behind_the_input_resize(tmp_path, arch, size, fmt):
    torch.manual_seed(0)
    x = torch.rand(5, 8, 80, 80)  # resized to `size` inside the graph, as with the cpu preset
    parity = export_module(build(arch, 8, input_size=size), x, tmp_path / ("m.onnx" if fmt == "onnx" else "m.pt"), fmt)
    assert parity["n_inputs"] == 5 and parity["max_abs_diff"] < 1e-4


@pytest.mark.filterwarnings("ignore::FutureWarning")  # torch.jit is deprecated upstream, still supported
def test_torchscript_export_matches_torch(runs):
    path = export(runs["surf"], "torchscript")
    side = json.loads(sidecar_path(path).read_text())
    assert side["parity"]["max_abs_diff"] < 1e-4 and side["format"] == "torchscript"
    x, reference = reference_inputs(runs["surf"])
    module = torch.jit.load(str(path))
    with torch.no_grad():
        assert np.abs(module(x).numpy() - reference).max() < 1e-4


@pytest.mark.parametrize("fmt", ["onnx", "torchscript"])
def test_policy_builds_the_training_input_and_matches_the_model(runs, fmt):
    run = runs["surf"]
    policy = load_policy(export(run, fmt, run / "policy" / f"p.{'onnx' if fmt == 'onnx' else 'pt'}"))
    ds = load(runs["data"])
    surf = load_maps(ds, "surf").maps
    data = PairDataset(ds, "test", indices=np.arange(5), maps=["surf"])
    _, model = load_run(run)
    for k in range(5):
        desired, current = ds.pairs("test")[k]
        maps = {"surf": (surf[current], surf[desired])}
        x = policy.input_array(ds.images[current], ds.images[desired], maps)
        np.testing.assert_array_equal(x[0], data[k][0].numpy())  # the training channel order, exactly
        with torch.no_grad():
            expected = model(torch.from_numpy(x)).numpy()[0]
        np.testing.assert_allclose(policy(ds.images[current], ds.images[desired], maps), expected, atol=1e-4)
    # The policy recomputes the maps with the trained parameters.
    np.testing.assert_array_equal(policy.maps_of(ds.images[3])["surf"], surf[3])


def test_policy_refuses_mismatched_inputs(runs, tmp_path):
    policy = load_policy(export(runs["surf"], "onnx"))
    ds = load(runs["data"])
    img, m = ds.images[0], load_maps(ds, "surf").maps[0]
    with pytest.raises(ValueError, match=r"trained with maps \['surf'\]; missing \['surf'\]"):
        policy(img, img)
    with pytest.raises(ValueError, match=r"unexpected \['seg'\]"):
        policy(img, img, {"surf": (m, m), "seg": (m, m)})
    with pytest.raises(ValueError, match=r"must have shape \(40, 40, 3\)"):
        policy(img[:20], img, {"surf": (m, m)})
    with pytest.raises(ValueError, match="must be uint8"):
        policy(img.astype(np.float32), img, {"surf": (m, m)})
    with pytest.raises(ValueError, match=r"current map of 'surf' must be uint8 of shape \(1, 40, 40\)"):
        policy(img, img, {"surf": (m[0, :20], m)})
    with pytest.raises(ValueError, match="must be a pair"):
        policy(img, img, {"surf": m})
    plain = load_policy(export(runs["none"], "onnx"))
    assert plain(img, img).shape == (6,)
    # One network thread (rollout processes) gives the same twist.
    np.testing.assert_allclose(load_policy(plain.path, threads=1)(img, img), plain(img, img), atol=1e-6)
    with pytest.raises(ValueError, match="threads must be an integer ≥ 1"):
        load_policy(plain.path, threads=0)
    with pytest.raises(ValueError, match="trained with maps none; unexpected"):
        plain(img, img, {"surf": (m, m)})
    lonely = tmp_path / "lonely.onnx"
    lonely.write_bytes((runs["none"] / "export" / "model.onnx").read_bytes())
    with pytest.raises(FileNotFoundError, match="has no sidecar"):
        load_policy(lonely)
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(b"garbage")
    side = json.loads((runs["none"] / "export" / "model.onnx.json").read_text())
    sidecar_path(broken).write_text(json.dumps(side))
    with pytest.raises(ValueError, match="sha256 differs"):
        load_policy(broken)
    del side["sha256"]  # sidecars need not record it: onnxruntime still refuses the file
    sidecar_path(broken).write_text(json.dumps(side))
    with pytest.raises(ValueError, match="not a loadable ONNX model"):
        load_policy(broken)
    with pytest.raises(ValueError, match="must be .onnx"):
        load_policy(sidecar_path(broken))


def test_export_bad_input(runs, tmp_path):
    with pytest.raises(ValueError, match="format must be one of"):
        export(runs["none"], "tflite")
    with pytest.raises(FileNotFoundError, match="run folder not found"):
        export(tmp_path / "missing", "onnx")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match="not a training run"):
        export(empty, "onnx")
    (tmp_path / "cfg-only").mkdir()
    (tmp_path / "cfg-only" / "config.json").write_text("{not json")
    with pytest.raises(RunError, match="not valid JSON"):
        export(tmp_path / "cfg-only", "onnx")


def test_a_bad_policy_sidecar_is_named_in_one_line(runs, tmp_path, capsys):
    from fusionservo.cli import main

    model = export(runs["none"], "onnx", tmp_path / "p.onnx")
    side = sidecar_path(model)
    good = json.loads(side.read_text())
    cases = {"[1, 2]": "must hold a JSON object (a fusionservo policy sidecar), got a JSON list",
             json.dumps({k: v for k, v in good.items() if k not in ("image_size", "map_specs")}): "lacks image_size, map_specs",
             json.dumps({**good, "image_size": "abc"}): "has a malformed image_size",
             json.dumps({**good, "in_channels": 8}): "records 8 input channels, but its images and maps make 6"}
    for text, message in cases.items():
        side.write_text(text)
        with pytest.raises(ValueError, match=re.escape(message)):
            load_policy(model)
        assert main(["servo", "--size", "40", "--controller", str(model), "--quiet", "--out", str(tmp_path / "r")]) == 2
        err = capsys.readouterr().err
        assert str(side) in err and message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "r").exists()


def test_a_swapped_model_is_refused_at_load(runs, tmp_path):
    model = export(runs["none"], "onnx", tmp_path / "p.onnx")
    model.write_bytes(export(runs["surf"], "onnx", tmp_path / "other.onnx").read_bytes())
    with pytest.raises(ValueError, match="not the model its sidecar p.onnx.json describes"):
        load_policy(model)
    side = json.loads(sidecar_path(model).read_text())
    del side["sha256"]  # no digest to compare: the model still has to take the recorded input
    sidecar_path(model).write_text(json.dumps(side))
    with pytest.raises(ValueError, match=r"does not take the input its sidecar records, shape \(1, 6, 40, 40\)"):
        load_policy(model)


@pytest.mark.parametrize("prefix", ["", "coarse-to-fine:"])
def test_servo_refuses_a_policy_for_another_image_size(runs, tmp_path, capsys, prefix):
    from fusionservo.cli import main

    model = export(runs["none"], "onnx", tmp_path / "p.onnx")
    assert main(["servo", "--size", "32", "--controller", prefix + str(model), "--episodes", "1", "--max-steps", "3",
                 "--quiet", "--out", str(tmp_path / "r")]) == 2
    assert "takes 40×40 images (its training dataset's), the scene is 32×32" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_export_requires_the_extension_of_its_format(runs, tmp_path, capsys):
    from fusionservo.cli import main

    for fmt, name, suffix in (("onnx", "model.txt", ".onnx"), ("torchscript", "model.onnx", ".pt")):
        assert main(["export", "--run", str(runs["none"]), "--format", fmt, "--out", str(tmp_path / name)]) == 2
        err = capsys.readouterr().err
        assert f"output file {tmp_path / name} must end in {suffix} for the {fmt} format" in err
        assert not (tmp_path / name).exists()


def test_export_errors_name_the_users_file_not_the_temporary_one(tmp_path):
    target = tmp_path / "m.onnx"
    target.mkdir()  # os.replace of the finished temporary file onto it fails
    with pytest.raises(OSError) as e:
        export_module(build("ribeiro", 6, input_size=32), torch.rand(2, 6, 32, 32), target, "onnx")
    assert str(e.value) == f"cannot write {target}: Is a directory"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.onnx"]
