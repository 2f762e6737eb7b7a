"""Training: the loss falls, resume equals an uninterrupted run, DDP on 2 gloo processes equals one
process with the same global batch, run files load weights-only, bad input fails clearly."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from fusionservo.data.dataset import DatasetError
from fusionservo.maps import MapSpec, compute_maps
from fusionservo.learn.config import PRESETS, resolve_config
from fusionservo.learn.run_folder import RunError, load_run
from fusionservo.learn.train import train
from test_learning_fixtures import make_dataset


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("train_data")
    ds = make_dataset(root / "ds", n=10, size=48)
    compute_maps(ds, MapSpec("seg"), progress=False)
    compute_maps(ds, MapSpec("moments-chaumette"), progress=False)
    return ds.root


def tiny(data, out, **kw) -> dict:
    """A config that trains in about a second: Ribeiro's small CNN at 32 px."""
    return {"data": data, "out": out, "preset": "cpu", "arch": "ribeiro", "input_size": 32, "batch_size": 8,
            "train_pairs_per_epoch": 32, "val_pairs": 12, "epochs": 2, "progress": False, **kw}


def history(run) -> list[dict]:
    with open(run / "metrics.csv") as f:
        return list(csv.DictReader(f))


def test_tiny_run_lowers_the_loss_and_writes_a_complete_run(data, tmp_path):
    run = train(tiny(data, tmp_path / "run", arch="resnet18", epochs=5, train_pairs_per_epoch=None, lr=3e-3))
    rows = history(run)
    assert [r["epoch"] for r in rows] == ["1", "2", "3", "4", "5"]
    assert list(rows[0]) == ["epoch", "train_loss", "val_loss", "lr", "time"]
    assert float(rows[-1]["train_loss"]) < 0.85 * float(rows[0]["train_loss"])
    # Every .pt file loads with weights_only=True, and best.pt is the best validation epoch.
    ckpt = torch.load(run / "checkpoint.pt", weights_only=True)
    best = torch.load(run / "best.pt", weights_only=True)
    vals = [float(r["val_loss"]) for r in rows]
    assert best["epoch"] == int(np.argmin(vals)) + 1 and ckpt["epoch"] == 5 and ckpt["finished"]
    meta = json.loads((run / "config.json").read_text())
    assert meta["config"]["seed"] == 0 and meta["config"]["preset"] == "cpu" and meta["preset_notes"]
    assert meta["derived"]["init"] == {"mode": "scratch"}
    assert meta["derived"]["channel_order"] == ["I1.R", "I1.G", "I1.B", "I2.R", "I2.G", "I2.B"]
    lab = meta["derived"]["label_standardization"]
    assert lab["enabled"] and len(lab["mean"]) == 6 and min(lab["std"]) > 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["epochs_completed"] == 5 and summary["train_samples_per_s_this_session"] > 0
    # The saved model outputs physical units: it inverts the label standardization.
    _, model = load_run(run)
    torch.testing.assert_close(model.label_std, torch.tensor(lab["std"], dtype=torch.float32))


def test_resume_equals_an_uninterrupted_run(data, tmp_path):
    # Ribeiro's net has dropout, so this also checks that the RNG states are restored.
    straight = train(tiny(data, tmp_path / "straight", epochs=3))
    train(tiny(data, tmp_path / "resumed", epochs=1))
    resumed = train(tiny(data, tmp_path / "resumed", epochs=3, resume=True))
    a = torch.load(straight / "checkpoint.pt", weights_only=True)
    b = torch.load(resumed / "checkpoint.pt", weights_only=True)
    for key, value in a["model"].items():
        assert torch.equal(value, b["model"][key]), key
    for k, state in a["optimizer"]["state"].items():
        assert torch.equal(state["exp_avg"], b["optimizer"]["state"][k]["exp_avg"])
    assert a["scheduler"] == b["scheduler"] and a["best_val"] == b["best_val"] and a["bad_epochs"] == b["bad_epochs"]
    assert [r["train_loss"] for r in history(straight)] == [r["train_loss"] for r in history(resumed)]
    # A finished run resumed again does nothing.
    assert train(tiny(data, tmp_path / "resumed", epochs=3, resume=True)) == resumed


def test_ddp_on_two_gloo_processes_matches_one_process(data, tmp_path):
    common = {"dropout": 0.0, "epochs": 2, "train_pairs_per_epoch": 32, "lr": 1e-3}
    single = train(tiny(data, tmp_path / "single", batch_size=8, **common))
    config = tmp_path / "ddp.json"
    config.write_text(json.dumps(tiny(str(data), str(tmp_path / "ddp"), batch_size=4, **common) | {"progress": False}))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                           "-m", "fusionservo.learn.train", str(config), "--quiet"],
                          capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    meta = json.loads((tmp_path / "ddp" / "config.json").read_text())
    assert meta["world_size"] == 2 and meta["global_batch"] == 8
    a = torch.load(single / "checkpoint.pt", weights_only=True)["model"]
    b = torch.load(tmp_path / "ddp" / "checkpoint.pt", weights_only=True)["model"]
    for key in a:
        torch.testing.assert_close(b[key], a[key], rtol=1e-4, atol=1e-5, msg=key)
    np.testing.assert_allclose([float(r["train_loss"]) for r in history(tmp_path / "ddp")],
                               [float(r["train_loss"]) for r in history(single)], rtol=1e-4)


def test_map_fusion_channels_and_two_stage_moment_model(data, tmp_path):
    run = train(tiny(data, tmp_path / "fused", maps=["seg", "moments-chaumette"], epochs=1))
    derived = json.loads((run / "config.json").read_text())["derived"]
    assert derived["in_channels"] == 6 + 2 * (1 + 3)
    assert derived["channel_order"][6:] == ["A1.seg", "A1.moments-chaumette[0]", "A1.moments-chaumette[1]",
                                            "A1.moments-chaumette[2]", "A2.seg", "A2.moments-chaumette[0]",
                                            "A2.moments-chaumette[1]", "A2.moments-chaumette[2]"]
    assert [s["kind"] for s in derived["map_specs"]] == ["seg", "moments-chaumette"]
    assert "normalization" in derived["map_specs"][1]
    # Seed 001 Fig. 5: moment maps alone, then their first layer seeds the 12-channel network.
    stage1 = train(tiny(data, tmp_path / "stage1", maps=["moments-chaumette"], use_images=False, epochs=1))
    assert json.loads((stage1 / "config.json").read_text())["derived"]["in_channels"] == 6
    stage2 = train(tiny(data, tmp_path / "stage2", maps=["moments-chaumette"], stage1_run=stage1, epochs=1))
    meta = json.loads((stage2 / "config.json").read_text())
    assert meta["derived"]["in_channels"] == 12 and meta["derived"]["init"]["map_channels_from"] == str(stage1)
    with pytest.raises(RunError, match="must be a maps-only run"):
        train(tiny(data, tmp_path / "bad", maps=["moments-chaumette"], stage1_run=stage2, epochs=1))


def test_presets_are_the_papers():
    p = resolve_config({"data": "d", "out": "o", "preset": "paper"})
    assert (p["arch"], p["lr"], p["lr_drop_factor"], p["lr_drop_period"], p["weight_decay"], p["batch_size"],
            p["epochs"], p["patience"], p["input_size"]) == ("resnet18", 1e-4, 0.1, 30, 1e-3, 256, 100, 10, 227)
    a = resolve_config({"data": "d", "out": "o", "preset": "paper-alexnet"})
    assert (a["arch"], a["batch_size"], a["lr"], a["epochs"], a["input_size"]) == ("alexnet", 64, 1e-4, 100, 227)
    c = resolve_config({"data": "d", "out": "o", "preset": "cpu", "epochs": 3})
    assert c["epochs"] == 3 and c["input_size"] == PRESETS["cpu"]["input_size"] < 227


def test_bad_input_raises_clear_errors(data, tmp_path):
    with pytest.raises(ValueError, match="unknown config keys"):
        resolve_config({"data": "d", "out": "o", "learning_rate": 1})
    with pytest.raises(ValueError, match="unknown preset"):
        resolve_config({"data": "d", "out": "o", "preset": "fast"})
    with pytest.raises(ValueError, match="needs 'data'"):
        resolve_config({"out": "o"})
    with pytest.raises(DatasetError, match="is not a dataset"):
        train(tiny(tmp_path / "nowhere", tmp_path / "r0"))
    with pytest.raises(DatasetError, match="maps 'surf' are not computed"):
        train(tiny(data, tmp_path / "r1", maps=["surf"]))
    with pytest.raises(ValueError, match="unknown map kind"):
        train(tiny(data, tmp_path / "r2", maps=["sift-3d"]))
    run = train(tiny(data, tmp_path / "run", epochs=1))
    with pytest.raises(RunError, match="already holds a training run"):
        train(tiny(data, run))
    with pytest.raises(RunError, match="lr: run has 0.001, asked 0.01"):
        train(tiny(data, run, lr=0.01, resume=True))
    # A corrupt or truncated checkpoint is refused with a message, not a traceback from torch.
    good = (run / "checkpoint.pt").read_bytes()
    (run / "checkpoint.pt").write_bytes(good[: len(good) // 2])
    with pytest.raises(RunError, match="corrupt or truncated"):
        train(tiny(data, run, epochs=2, resume=True))
    (run / "best.pt").write_bytes(b"\0" * 100)
    with pytest.raises(RunError, match="corrupt or truncated"):
        load_run(run)
    with pytest.raises(FileNotFoundError, match="run folder not found"):
        load_run(tmp_path / "no-run")
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("x")
    with pytest.raises(RunError, match="non-empty folder that is not a run"):
        train(tiny(data, tmp_path / "junk"))
    with pytest.raises(RunError, match="fewer than one global batch"):
        train(tiny(data, tmp_path / "r3", train_pairs_per_epoch=4))


def test_early_stopping_keeps_the_best_epoch_and_stays_stopped(data, tmp_path, monkeypatch):
    import fusionservo.learn.train as t

    scripted = iter([1.0, 0.5, 0.7, 0.9, 0.8, 0.1])
    monkeypatch.setattr(t, "_validate", lambda *a, **k: next(scripted))
    run = train(tiny(data, tmp_path / "run", epochs=6, patience=3))
    rows = history(run)
    assert [float(r["val_loss"]) for r in rows] == [1.0, 0.5, 0.7, 0.9, 0.8]  # 3 epochs without improvement
    ckpt = torch.load(run / "checkpoint.pt", weights_only=True)
    assert ckpt["stop_reason"] == "early stopping" and ckpt["bad_epochs"] == 3 and ckpt["best_epoch"] == 2
    assert torch.load(run / "best.pt", weights_only=True)["epoch"] == 2
    assert json.loads((run / "summary.json").read_text())["stop_reason"] == "early stopping"
    train(tiny(data, run, epochs=6, patience=3, resume=True))
    assert len(history(run)) == 5
