"""Benchmark: SURF map latency beside OpenCV detectors and scikit-image, and map caching of a dataset.

    python bench/bench_maps.py [--data DIR] [--repeat 200] [--kinds surf,brisk,...]

(1) Median time of one SURF map (RGB → grey → our Fast-Hessian → Gaussian point map) of a
227×227 image, printed beside OpenCV ORB, BRISK and SIFT detection and scikit-image's
``hessian_matrix_det`` at three scales on the same image. Target: SURF map ≤ 1 ms.
(2) ``compute_maps`` of every kind on a 600-image dataset (generated in a temporary folder
without ``--data``). Target: ≤ 10 s per kind.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time

import cv2
import numpy as np
from skimage.feature import hessian_matrix_det

from fusionservo.data.dataset import generate, load
from fusionservo.maps import KINDS, MapSpec, compute_maps, point_maps
from fusionservo._io import rgb_to_grey as to_gray


from _timing import median_ms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data")
    ap.add_argument("--repeat", type=int, default=200)
    ap.add_argument("--kinds", default=",".join(KINDS))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        ds = load(args.data) if args.data else generate(os.path.join(tmp, "ds"), n=600, progress=False)
        rgb = np.asarray(ds.images[0])
        gray = to_gray(rgb)
        # Detectors are built once, outside the timing (BRISK's constructor alone takes ~25 ms).
        orb, brisk, sift = cv2.ORB_create(nfeatures=500), cv2.BRISK_create(), cv2.SIFT_create()
        latency = {
            "surf_map (ours, RGB→map)": median_ms(lambda: point_maps(rgb[None], "surf"), args.repeat),
            "ORB detect (OpenCV)": median_ms(lambda: orb.detect(gray, None), args.repeat),
            "BRISK detect (OpenCV)": median_ms(lambda: brisk.detect(gray, None), args.repeat),
            "SIFT detect (OpenCV)": median_ms(lambda: sift.detect(gray, None), args.repeat),
            "hessian_matrix_det ×3 σ (skimage)": median_ms(
                lambda: [hessian_matrix_det(gray, sigma=s, approximate=True) for s in (1.2, 2.0, 2.8)], max(10, args.repeat // 10)),
        }
        print(f"one {rgb.shape[1]}×{rgb.shape[0]} image, median of {args.repeat}:")
        for name, ms in latency.items():
            print(f"  {name:<36}{ms:8.3f} ms")
        caching = {}
        for kind in args.kinds.split(","):
            shutil.rmtree(ds.root / "maps" / kind, ignore_errors=True)
            t0 = time.perf_counter()
            compute_maps(ds, MapSpec(kind), progress=False)
            caching[kind] = time.perf_counter() - t0
        print(f"compute_maps on {ds.n_images} images ({os.cpu_count()} cores):")
        for kind, s in caching.items():
            print(f"  {kind:<20}{s:7.2f} s")
        print(json.dumps({"latency_ms": latency, "compute_maps_s": caching, "n_images": ds.n_images}))


if __name__ == "__main__":
    main()
