"""The headless binary ``fusionservo-loop`` (built here by cargo) running an exported policy in
embedded Python: the same episodes as ``fusionservo.loop.servo``, and clear errors."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from fusionservo.loop import servo
from fusionservo.learn.export import export
from fusionservo.maps import MapSpec, compute_maps
from fusionservo.learn.train import train
from test_learning_fixtures import make_dataset

ROOT = Path(__file__).resolve().parents[1]


def _activated() -> dict:
    env = dict(os.environ)
    if sys.prefix != sys.base_prefix:
        env["VIRTUAL_ENV"] = sys.prefix
        env["PATH"] = os.pathsep.join([str(Path(sys.prefix) / "bin"), env["PATH"]])
    return env


def _bare() -> dict:
    """The environment with the tests' virtual environment not activated: no VIRTUAL_ENV, not on PATH."""
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME")}
    env["PATH"] = os.pathsep.join(p for p in env["PATH"].split(os.pathsep) if not p.startswith(sys.prefix))
    return env


@pytest.fixture(scope="module")
def binary() -> Path:
    if shutil.which("cargo") is None:
        pytest.skip("cargo is not installed")
    # Built as from the activated environment (scripts/run.sh): PyO3 links the tests' interpreter.
    subprocess.run(["cargo", "build", "-q", "-p", "fusionservo-cli"], cwd=ROOT, check=True, env=_activated())
    meta = subprocess.run(["cargo", "metadata", "--format-version", "1", "--no-deps"], cwd=ROOT, check=True,
                          capture_output=True, text=True)
    return Path(json.loads(meta.stdout)["target_directory"]) / "debug" / "fusionservo-loop"


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    """A SURF-fused policy from a one-epoch run, exported to ONNX, and its dataset."""
    root = tmp_path_factory.mktemp("loop-binary")
    ds = make_dataset(root / "ds", n=12, size=40)
    compute_maps(ds, MapSpec("surf"), progress=False)
    run = train({"data": ds.root, "preset": "cpu", "arch": "ribeiro", "input_size": 32, "batch_size": 8,
                 "train_pairs_per_epoch": 16, "val_pairs": 8, "epochs": 1, "progress": False, "maps": ["surf"],
                 "out": root / "run"})
    return export(run, "onnx"), ds


def run_binary(binary: Path, config: dict, folder: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    path = folder / "episodes.json"
    path.write_text(json.dumps(config))
    return subprocess.run([str(binary), str(path)], capture_output=True, text=True, env=env or os.environ.copy())


def test_embedded_policy_gives_the_episodes_of_the_python_api(binary, policy, tmp_path):
    model, ds = policy
    starts = servo.start_poses(ds.scene(), 2, seed=11)
    config = {"dataset": str(ds.root), "controller": str(model), "starts": starts.tolist(), "max_steps": 12,
              "out": "out", "image_every": 4}
    done = run_binary(binary, config, tmp_path)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert len(lines) == 3 and lines[2].startswith("2 episodes success_rate=")

    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    expected = servo.run_episodes(ds.scene(), servo.load_controller(str(model)), starts,
                                  settings=servo.LoopSettings(max_steps=12))
    for row, want in zip(summary["episodes"], expected):
        assert row["controller"] == str(model)
        assert row["stop_reason"] == want.stop_reason
        m = row["metrics"]
        # The same renderer, maps, network and kinematics on both paths: the same trajectory.
        assert m["steps"] == want.metrics["steps"]
        assert m["final_translation_error_m"] == pytest.approx(want.metrics["final_translation_error_m"], rel=1e-9, abs=1e-12)
        assert m["final_rotation_error_rad"] == pytest.approx(want.metrics["final_rotation_error_rad"], rel=1e-9, abs=1e-12)
        assert m["final_pixel_mse"] == pytest.approx(want.metrics["final_pixel_mse"], rel=1e-9)
        with open(row["mcap"], "rb") as f:
            twists = [json.loads(msg.data) for _, ch, msg in make_reader(f).iter_messages(topics=["/servo/twist"])]
        # Step 0 (the start, zero twist) and one per command, equal to the Python API's commands.
        logged = np.array([[t["commanded"][k] for k in ("vx", "vy", "vz", "wx", "wy", "wz")] for t in twists])
        np.testing.assert_allclose(logged, want.commanded_twist, rtol=1e-9, atol=1e-15)
    assert Path(summary["episodes"][0]["mcap"]).name.endswith("model.onnx_000.mcap")
    # The policy moved the camera.
    assert np.abs(expected[0].commanded_twist[1]).max() > 0


def test_policy_errors_exit_2_and_write_nothing(binary, policy, tmp_path):
    model, ds = policy
    base = {"dataset": str(ds.root), "starts": [ds.scene().reference_pose.tolist()], "out": "out"}

    missing = run_binary(binary, {**base, "controller": str(tmp_path / "none.onnx")}, tmp_path)
    assert missing.returncode == 2
    assert missing.stderr.startswith(f"fusionservo-loop: error: cannot load the policy {tmp_path / 'none.onnx'}")
    assert not (tmp_path / "out").exists()

    # VIRTUAL_ENV naming an environment without fusionservo: it wins over the one built in, and the error says so.
    (tmp_path / "empty-venv").mkdir()
    outside = run_binary(binary, {**base, "controller": str(model)}, tmp_path, env={**_bare(), "VIRTUAL_ENV": str(tmp_path / "empty-venv")})
    assert outside.returncode == 2
    assert "cannot import fusionservo" in outside.stderr and "VIRTUAL_ENV" in outside.stderr
    assert len(outside.stderr.splitlines()) == 1 and not (tmp_path / "out").exists()

    other = make_dataset(tmp_path / "other", n=4, size=32)
    small = run_binary(binary, {**base, "dataset": str(other.root), "controller": str(model)}, tmp_path)
    assert small.returncode == 2 and "cannot run on this dataset's images" in small.stderr
    assert not (tmp_path / "out").exists()

    wrong = run_binary(binary, {**base, "controller": "model.h5"}, tmp_path)
    assert wrong.returncode == 2 and 'expected "pbvs", "label", "label-printed", "ibvs" or a .onnx / .pt policy file' in wrong.stderr


def test_benchmark_runs_the_binary_from_a_venv_that_is_not_activated(binary, policy, tmp_path):
    """``VENV/bin/python bench/bench_loop.py`` with no ``activate``: the benchmark hands the binary the
    environment of the interpreter it runs in (``bench_loop.loop_env``), so the embedded Python imports fusionservo."""
    if sys.prefix == sys.base_prefix:
        pytest.skip("the tests do not run in a virtual environment")
    model, ds = policy
    config = tmp_path / "episodes.json"
    config.write_text(json.dumps({"dataset": str(ds.root), "controller": str(model), "max_steps": 3, "out": str(tmp_path / "out"),
                                  "starts": [ds.scene().reference_pose.tolist()], "mcap": False}))
    code = f"""
import subprocess, sys
sys.path.insert(0, {str(ROOT / 'bench')!r})
from bench_loop import loop_env
done = subprocess.run([{str(binary)!r}, {str(config)!r}], capture_output=True, text=True, env=loop_env())
sys.stderr.write(done.stderr)
sys.exit(done.returncode)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=_bare(), timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["episodes"][0]["metrics"]["steps"] >= 1
    # The binary alone, venv not activated: it finds the environment it was built in.
    config.write_text(config.read_text().replace(str(tmp_path / "out"), str(tmp_path / "out2")))
    alone = subprocess.run([str(binary), str(config)], capture_output=True, text=True, env=_bare(), timeout=300)
    assert alone.returncode == 0, alone.stderr
    assert (tmp_path / "out2" / "summary.json").is_file()
