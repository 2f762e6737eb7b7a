"""Benchmark: exported-policy latency and closed-loop step rates, with the time per stage.

    python bench/bench_loop.py [--steps 400] [--repeat 50]

(1) Batch-1 latency of a SURF-fusion ResNet-18 (8 channels, 227×227) in torch eager,
TorchScript and onnxruntime, same run. Target: onnxruntime ≤ 10 ms. The network comes from a
one-epoch training on a small generated dataset: latency does not depend on the weights.
(2) UR5 loop steps/s with the PBVS oracle (render + kinematics + collision + metrics), MCAP
logging off, on with every image, and on with every 10th image. Target ≥ 1000 Hz at 227×227.
(3) The full loop with the ONNX SURF policy (render, SURF maps of the current image, network,
kinematics). Target ≥ 60 Hz. Stage times are measured separately in the same run. Both also for
the ``cpu`` preset's network, which resizes its input to 112×112 inside the model, and for the
``servo`` preset's (``resnet18-quarter`` at 96×96), and the no-fusion one issue 11 deploys,
run antisymmetric (both image orders, one batch of two).
(4) The same cpu-preset policy in the headless binary ``fusionservo-loop`` (release build, embedded
Python): steps/s from two runs of N and 1 steps, so interpreter start and model load cancel.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from fusionservo.data.dataset import generate
from fusionservo.learn.export import export
from fusionservo.maps import MapSpec, compute_maps, point_maps
from fusionservo.policy import load_policy
from fusionservo.data.scene import Scene
from fusionservo.loop.servo import LoopSettings, PolicyController, run_episodes, start_poses
from fusionservo.learn.run_folder import load_run
from fusionservo.learn.train import train


from _timing import median_ms


def steps_per_s(scene, controller, steps: int, **kw) -> float:
    starts = start_poses(scene, 1, 1000)
    settings = LoopSettings(max_steps=steps, converge_twist=0.0)
    t0 = time.perf_counter()
    (r,) = run_episodes(scene, controller, starts, lam=0.25, settings=settings, **kw)
    return (len(r.time) - 1) / (time.perf_counter() - t0)


def loop_env(base: dict | None = None) -> dict:
    """The environment for building and running ``fusionservo-loop`` from this interpreter, activated
    or not, as ``source VENV/bin/activate`` sets it: the embedded Python finds the virtual
    environment's packages through ``VIRTUAL_ENV``, and cargo's PyO3 finds its ``python3`` first on
    ``PATH`` (the interpreter an activated build links), so ``VENV/bin/python bench/bench_loop.py`` works as is."""
    env = dict(os.environ if base is None else base)
    if sys.prefix != sys.base_prefix:  # a virtual environment: the embedded interpreter starts from the base one
        env["VIRTUAL_ENV"] = sys.prefix
        env["PATH"] = os.pathsep.join([str(Path(sys.prefix) / "bin"), env.get("PATH", "")])
    return env


def binary_steps_per_s(scene, ds_root: Path, policy_path: Path, steps: int, tmp: Path) -> float | None:
    """Steps/s of ``fusionservo-loop`` (release) running the policy, or None without cargo."""
    if shutil.which("cargo") is None:
        return None
    root = Path(__file__).resolve().parents[1]
    env = loop_env()
    subprocess.run(["cargo", "build", "--release", "-q", "-p", "fusionservo-cli"], cwd=root, check=True, env=env)
    meta = json.loads(subprocess.run(["cargo", "metadata", "--format-version", "1", "--no-deps"], cwd=root,
                                     check=True, capture_output=True, text=True).stdout)
    binary = Path(meta["target_directory"]) / "release" / "fusionservo-loop"
    timed = []
    for n in (1, steps):
        cfg = tmp / f"loop{n}.json"
        cfg.write_text(json.dumps({"dataset": str(ds_root), "controller": str(policy_path), "max_steps": n,
                                   "starts": start_poses(scene, 1, 1000).tolist(), "out": str(tmp / f"loop{n}"), "mcap": False}))
        t0 = time.perf_counter()
        done = subprocess.run([str(binary), str(cfg)], capture_output=True, text=True, env=env)
        elapsed = time.perf_counter() - t0
        if done.returncode != 0:
            raise RuntimeError(f"fusionservo-loop failed: {done.stderr.strip()}")
        episode = json.loads((tmp / f"loop{n}" / "summary.json").read_text())["episodes"][0]
        if episode["stop_reason"] != "max_steps":
            raise RuntimeError(f"the timed episode stopped early ({episode['stop_reason']}); steps/s would not compare")
        timed.append((episode["metrics"]["steps"], elapsed))
    (n1, t1), (n2, t2) = timed
    return (n2 - n1) / (t2 - t1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=50)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scene = Scene.load("builtin:coffee", 227)
        ds = generate(tmp / "ds", scene, n=20, progress=False)
        compute_maps(ds, MapSpec("surf"), progress=False)
        runs = {size: train({"data": str(ds.root), "out": str(tmp / f"run{size}"), "preset": "cpu", "maps": ["surf"],
                             "input_size": size, "epochs": 1, "train_pairs_per_epoch": 16, "val_pairs": 8, "batch_size": 8,
                             "norm_pairs": 8, "progress": False}) for size in (227, 112)}
        servo_runs = {maps: train({"data": str(ds.root), "out": str(tmp / f"run-servo-{maps or 'none'}"), "preset": "servo",
                                   "maps": [maps] if maps else [], "epochs": 1, "train_pairs_per_epoch": 16,
                                   "val_pairs": 8, "batch_size": 8, "norm_pairs": 8, "progress": False})
                      for maps in ("surf", None)}
        run = runs[227]
        onnx_path, ts_path = export(run, "onnx"), export(run, "torchscript")
        cpu_policy = load_policy(export(runs[112], "onnx"))
        servo_policy = load_policy(export(servo_runs["surf"], "onnx"))
        deployed = load_policy(export(servo_runs[None], "onnx"))  # issue 11's: no fusion, run antisymmetric
        _, model = load_run(run)
        model.eval()
        x = torch.rand(1, 8, 227, 227)
        ts = torch.jit.load(str(ts_path))
        import onnxruntime as ort

        sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
        name = sess.get_inputs()[0].name
        with torch.inference_mode():
            latency = {"torch eager": median_ms(lambda: model(x), args.repeat),
                       "TorchScript": median_ms(lambda: ts(x), args.repeat),
                       "onnxruntime": median_ms(lambda: sess.run(None, {name: x.numpy()}), args.repeat)}
        policy = load_policy(onnx_path)
        img = np.asarray(ds.images[0])
        stages = {"render one view": median_ms(lambda: scene.render(scene.reference_pose), args.repeat),
                  "SURF map of one view": median_ms(lambda: point_maps(img[None]), args.repeat),
                  "policy call (input assembly + onnxruntime)": median_ms(
                      lambda: policy(img, img, {"surf": (policy.maps_of(img)["surf"], policy.maps_of(img)["surf"])}), args.repeat // 2)}
        loop = {"pbvs, logging off": steps_per_s(scene, "pbvs", args.steps)}
        loop["pbvs, MCAP every image"] = steps_per_s(scene, "pbvs", args.steps, mcap_dir=tmp / "mcap1", image_every=1)
        loop["pbvs, MCAP every 10th image"] = steps_per_s(scene, "pbvs", args.steps, mcap_dir=tmp / "mcap10", image_every=10)
        loop["ONNX SURF policy, logging off"] = steps_per_s(scene, PolicyController(policy, "surf-onnx"), max(20, args.steps // 8))
        # The cpu preset's networks resize their input to 112×112 inside the model.
        latency["onnxruntime, cpu preset (112 inside)"] = median_ms(lambda: cpu_policy._run(x.numpy()), args.repeat)
        loop["ONNX SURF policy, cpu preset"] = steps_per_s(scene, PolicyController(cpu_policy, "surf-onnx-112"), max(20, args.steps // 4))
        # The servo preset: resnet18-quarter, 96×96 inside.
        latency["onnxruntime, servo preset (resnet18-quarter, 96)"] = median_ms(lambda: servo_policy._run(x.numpy()), args.repeat)
        loop["ONNX SURF policy, servo preset"] = steps_per_s(scene, PolicyController(servo_policy, "surf-onnx-servo"),
                                                             max(20, args.steps // 4))
        # What issue 11 deploys: the no-fusion servo-preset policy on both image orders, one batch of two.
        x6 = np.repeat(x.numpy()[:, :6], 2, axis=0)
        latency["onnxruntime, servo preset, no fusion, batch 2 (antisymmetric)"] = median_ms(lambda: deployed._run(x6),
                                                                                           args.repeat)
        loop["ONNX policy, servo preset, no fusion, antisymmetric"] = steps_per_s(
            scene, PolicyController(deployed, "nofusion-onnx-servo", antisymmetric=True), max(20, args.steps // 4))
        headless = binary_steps_per_s(scene, ds.root, Path(cpu_policy.path), max(20, args.steps // 4), tmp)
        if headless is not None:
            loop["fusionservo-loop, cpu preset policy"] = headless
    print("batch-1 latency, SURF ResNet-18 (8×227×227), median:")
    for k, v in latency.items():
        print(f"  {k:<64}{v:8.2f} ms")
    print("stage times, median:")
    for k, v in stages.items():
        print(f"  {k:<44}{v:8.3f} ms")
    print("closed loop on the UR5 at 227×227:")
    for k, v in loop.items():
        print(f"  {k:<52}{v:9.1f} steps/s")
    print(json.dumps({"latency_ms": latency, "stages_ms": stages, "loop_steps_per_s": loop, "torch_threads": torch.get_num_threads()}))


if __name__ == "__main__":
    main()
