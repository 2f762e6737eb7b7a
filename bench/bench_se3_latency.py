"""Benchmark: latency of seed 002's pose estimator per 168×384 RGB-D frame with onnxruntime on the
CPU (issue 14's target: ≤ 5 ms on 2 cores), against torch eager on the same frames in the same run.

    python bench/bench_se3_latency.py [--run RUN] [--preset cpu|paper] [--threads 2] [--frames 200]

One frame at a time, as in the loop: the resize to the network's input (RGB area-averaged, depth
nearest: ``fusionservo.se3.export.estimator_input``) plus the estimator (encoder and head, no
decoder) exported by ``fusionservo se3 export``. With ``--run`` it times that run's export
(written if missing); without, the default network of ``--preset``'s shape with its initial weights,
exported to a temporary folder (the latency does not depend on the weights). Frames are a
rendered flipping box when no run is given. Prints JSON: median and 95th-percentile ms per
frame of each, their ratio, and whether the target holds.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(__file__))

from fusionservo.data.demos import DemoSettings, generate_demos, load_demos  # noqa: E402
from fusionservo.learn.export import export_module  # noqa: E402
from fusionservo.se3.export import _Estimator, estimator_input, export_se3  # noqa: E402
from fusionservo.se3.presets import PRESETS  # noqa: E402
from fusionservo.se3.train import build_model, load_se3_run, resized_frames, resolve  # noqa: E402

TARGET_MS = 5.0


def times_ms(fn, frames) -> list[float]:
    fn(*frames[0])  # warm-up
    out = []
    for f in frames:
        t0 = time.perf_counter()
        fn(*f)
        out.append(1e3 * (time.perf_counter() - t0))
    return out


def summary(ms: list[float]) -> dict:
    return {"median_ms": round(statistics.median(ms), 3), "p95_ms": round(float(np.percentile(ms, 95)), 3)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", help="an se3 run folder (default: an untrained network of --preset's shape)")
    ap.add_argument("--preset", choices=tuple(PRESETS), default="cpu")
    ap.add_argument("--threads", type=int, default=2, help="threads of onnxruntime and torch (default 2: this machine)")
    ap.add_argument("--frames", type=int, default=200)
    args = ap.parse_args()
    import onnxruntime as ort

    torch.set_num_threads(args.threads)
    tmp = Path(tempfile.mkdtemp(prefix="se3-latency-"))
    if args.run:
        meta, net = load_se3_run(args.run)
        size = tuple(meta["config"]["input_size"])
        path = Path(args.run) / "export" / "pose.onnx"
        if not path.is_file():
            export_se3(args.run)
        d = load_demos(meta["config"]["demos"])
    else:
        d = generate_demos(tmp / "demos", "flip-box", DemoSettings(frames=3 * max(2, args.frames) + 3), progress=False)
        cfg = resolve({"demos": str(d.root), "out": str(tmp / "run"), "preset": args.preset})  # the default network
        size = tuple(cfg["input_size"])
        f, K = resized_frames(d, size)
        net = build_model(cfg, K).eval()
        path = tmp / "pose.onnx"
        export_module(_Estimator(net), net.input_of(*(torch.tensor(f[0][k][:4]) for k in ("rgb", "depth", "mask"))), path, "onnx")
    demo = d.demos[0]
    n = min(args.frames, len(demo.left))
    moving = next(o["id"] for o in d.meta["objects"] if o["moving"])
    masked = net.inputs == "rgbdm"  # the mask is resized (and passed) only to a network that takes it
    frames = [(np.asarray(demo.left[t]), np.asarray(demo.depth[t]), np.asarray(demo.mask[t]) == moving if masked else None)
              for t in range(n)]
    options = ort.SessionOptions()
    options.intra_op_num_threads = args.threads
    options.inter_op_num_threads = 1
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])

    def onnx_frame(rgb, depth, mask):
        return session.run(None, {"input": estimator_input(rgb, depth, size, mask)})[0]

    def torch_frame(rgb, depth, mask):
        with torch.no_grad():
            return net.pose(torch.from_numpy(estimator_input(rgb, depth, size, mask)))

    ours, eager = times_ms(onnx_frame, frames), times_ms(torch_frame, frames)
    report = {"frame": list(np.asarray(demo.left[0]).shape[:2]), "input_size": list(size), "threads": args.threads, "frames": n,
              "onnxruntime": summary(ours), "torch_eager": summary(eager),
              "torch_over_onnxruntime": round(statistics.median(eager) / statistics.median(ours), 2),
              "target_ms": TARGET_MS, "target_met": statistics.median(ours) <= TARGET_MS,
              "model": str(args.run or f"untrained {args.preset} preset")}
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
