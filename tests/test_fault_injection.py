"""Issue 12, fault injection: every long command is killed (SIGKILL, SIGTERM) at random points,
then rerun. Nothing half-written may load, the rerun must succeed, and its result must equal an
uninterrupted run's. Trials are bounded (two per command) and the kill points seeded, so a
failure reproduces."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from fusionservo.data.dataset import DatasetError, load
from fusionservo.learn.run_folder import RunError, load_pt
from fusionservo.maps.store import load_maps

from test_learning_fixtures import make_dataset

TRAIN = ["--preset", "cpu", "--arch", "ribeiro", "--input-size", "32", "--batch-size", "8",
         "--pairs-per-epoch", "32", "--epochs", "3", "--quiet"]
SIGNALS = (signal.SIGKILL, signal.SIGTERM)


def cli(args: list[str], **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    return subprocess.Popen([sys.executable, "-m", "fusionservo.cli", *map(str, args)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, **kw)


def finish(args: list[str]) -> float:
    """Runs a command to the end; its wall time."""
    t0 = time.perf_counter()
    p = cli(args)
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    return time.perf_counter() - t0


def killed(args: list[str], after: float, sig: int) -> None:
    p = cli(args)
    try:
        p.wait(timeout=after)
    except subprocess.TimeoutExpired:
        p.send_signal(sig)
        p.wait(timeout=120)


def kill_points(t_ref: float, seed: int) -> list[float]:
    """One kill point per signal, uniform over the command's run (its start-up included)."""
    rng = np.random.default_rng(seed)
    return list(rng.uniform(0.3, 0.95 * t_ref, len(SIGNALS)))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("fi") / "ds", n=10, size=32)


def same_dataset(a: Path, b: Path) -> None:
    for name in ("images.npy", "poses.npy", "pairs_train.npy", "pairs_val.npy", "pairs_test.npy"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def kill_and_rerun(args: list, tmp_path: Path, t_ref: float, seed: int, summary: str, result) -> None:
    """Kills ``args + [OUT]`` once per signal, checks that a ``summary`` left behind is whole JSON,
    reruns it and compares ``result(OUT)`` with the uninterrupted run's in ``tmp_path/ref``."""
    for k, (after, sig) in enumerate(zip(kill_points(t_ref, seed), SIGNALS)):
        out = tmp_path / f"run{k}"
        killed([*args, out], after, sig)
        if (out / summary).exists():
            json.loads((out / summary).read_text())
        finish([*args, out])
        assert result(out) == result(tmp_path / "ref")


def loads_whole_or_not_at_all(loader, *args) -> None:
    try:
        loader(*args)
    except (DatasetError, RunError, FileNotFoundError):
        pass


def test_generate(tmp_path):
    args = ["generate", "--n", "40", "--size", "64", "--quiet", "--out"]
    t_ref = finish([*args, tmp_path / "ref"])
    for k, (after, sig) in enumerate(zip(kill_points(t_ref, 1), SIGNALS)):
        out = tmp_path / f"run{k}"
        killed([*args, out], after, sig)
        loads_whole_or_not_at_all(load, out)
        finish([*args, out])
        same_dataset(out, tmp_path / "ref")
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(f".run{k}")) == []


def test_maps(data, tmp_path):
    ref = tmp_path / "ref"
    shutil.copytree(data.root, ref)
    t_ref = finish(["maps", "--data", ref, "--kind", "seg", "--quiet"])
    for k, (after, sig) in enumerate(zip(kill_points(t_ref, 2), SIGNALS)):
        root = tmp_path / f"ds{k}"
        shutil.copytree(data.root, root)
        killed(["maps", "--data", root, "--kind", "seg", "--quiet"], after, sig)
        loads_whole_or_not_at_all(load_maps, root, "seg")
        finish(["maps", "--data", root, "--kind", "seg", "--quiet"])
        assert np.array_equal(load_maps(root, "seg").maps, load_maps(ref, "seg").maps)
        assert [p.name for p in (root / "maps").iterdir()] == ["seg"]


def test_train(data, tmp_path):
    t_ref = finish(["train", "--data", data.root, *TRAIN, "--out", tmp_path / "ref"])
    want = torch.load(tmp_path / "ref" / "checkpoint.pt", weights_only=True)["model"]
    for k, (after, sig) in enumerate(zip(kill_points(t_ref, 3), SIGNALS)):
        out = tmp_path / f"run{k}"
        killed(["train", "--data", data.root, *TRAIN, "--out", out], after, sig)
        if (out / "checkpoint.pt").exists():
            load_pt(out / "checkpoint.pt", "checkpoint")  # whole, or not there
        resume = ["--resume"] if (out / "config.json").exists() else []
        finish(["train", "--data", data.root, *TRAIN, *resume, "--out", out])
        got = torch.load(out / "checkpoint.pt", weights_only=True)["model"]
        assert all(torch.equal(got[key], value) for key, value in want.items())
        assert not list(out.glob(".*"))


def test_ablate(data, tmp_path):
    grid = tmp_path / "grid.json"
    grid.write_text(json.dumps({"base": {"data": str(data.root), "preset": "cpu", "arch": "ribeiro", "input_size": 32,
                                         "batch_size": 8, "train_pairs_per_epoch": 16, "val_pairs": 8, "epochs": 1},
                                "configs": [{"name": "a"}, {"name": "b", "lr": 3e-4}]}))
    args = ["ablate", "--grid", grid, "--seeds", "0", "--max-pairs", "16", "--quiet", "--out"]
    t_ref = finish([*args, tmp_path / "ref"])

    def rows(out: Path) -> list:
        return [[s["rel_rmse"] for s in r["seeds"]] for r in json.loads((out / "ablation.json").read_text())["rows"]]

    kill_and_rerun(args, tmp_path, t_ref, 4, "ablation.json", rows)


def servo_files(out: Path) -> set[str]:
    return {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file() and not p.name.startswith(".")}


def test_servo(tmp_path):
    args = ["servo", "--controller", "pbvs", "--controller", "ibvs", "--episodes", "4", "--max-steps", "80",
            "--size", "64", "--quiet", "--out"]
    t_ref = finish([*args, tmp_path / "ref"])

    def episodes(out: Path) -> list:
        return [(e["controller"], e["final_translation_error_m"], e["final_rotation_error_rad"]) for e in
                json.loads((out / "summary.json").read_text())["episodes"]]

    kill_and_rerun(args, tmp_path, t_ref, 5, "summary.json", lambda out: (episodes(out), servo_files(out)))


def test_demo(tmp_path):
    args = ["demo", "--quick", "--quiet", "--out"]
    t_ref = finish([*args, tmp_path / "ref"])

    def servo(out: Path) -> dict:
        return json.loads((out / "summary.json").read_text())["servo"]

    after = kill_points(t_ref, 6)[0]
    out = tmp_path / "run"
    killed([*args, out], after, signal.SIGKILL)
    finish([*args, out])
    assert servo(out) == servo(tmp_path / "ref")
