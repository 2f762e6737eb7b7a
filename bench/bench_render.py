"""Benchmark: our renderer vs ``cv2.warpPerspective`` + fill, and ``fusionservo generate``, same run.

    python bench/bench_render.py [--n 600] [--size 227] [--repeat 3]

Renders ``n`` views of the default scene from the dataset's pose sampler (a) with
``Scene.render`` (Rust, one batched call, both cores) and (b) with one ``cv2.warpPerspective``
per view (OpenCV's own threads, constant border = the same fill colour, homographies computed
beforehand and not timed). Prints best-of-``repeat`` times, the ratio ours/OpenCV (target ≤ 1.0,
goal 0.5) and the wall time of generating a whole ``n``-image dataset (target ≤ 10 s for 600).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import cv2
import numpy as np

from fusionservo import geometry as g
from fusionservo.data.dataset import generate
from fusionservo.data.sampler import PoseSampler
from fusionservo.data.scene import Scene


from _timing import best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=600)
    ap.add_argument("--size", type=int, default=227)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    scene = Scene.load("builtin:coffee", args.size)
    poses = PoseSampler().sample(scene.reference_pose, args.n, np.random.default_rng(0))
    w1 = g.pose_to_matrix(scene.reference_pose)
    n1 = -(w1[:3, :3].T @ scene.plane_normal)
    d1 = -(scene.plane_distance - scene.plane_normal @ w1[:3, 3])
    hs = g.plane_homography(scene.K, np.linalg.inv(g.pose_to_matrix(poses)) @ w1, n1, d1)
    h, w = scene.size
    fill = tuple(int(c) for c in scene.fill)

    def opencv():
        return [cv2.warpPerspective(scene.image, H, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=fill) for H in hs]

    ours_t = best(lambda: scene.render(poses), args.repeat)
    cv_t = best(opencv, args.repeat)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        generate(os.path.join(tmp, "ds"), scene, n=args.n, progress=False)
        gen_t = time.perf_counter() - t0
    result = {"n": args.n, "size": args.size, "cores": os.cpu_count(), "opencv_threads": cv2.getNumThreads(),
              "ours_s": ours_t, "opencv_s": cv_t, "ratio_ours_over_opencv": ours_t / cv_t, "generate_s": gen_t}
    print(f"render {args.n} views at {args.size}×{args.size}: ours {ours_t * 1e3:.1f} ms, "
          f"OpenCV warpPerspective {cv_t * 1e3:.1f} ms, ratio {ours_t / cv_t:.2f} (target ≤ 1.0, goal 0.5)")
    print(f"fusionservo generate, {args.n} images: {gen_t:.2f} s (target ≤ 10 s)")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
