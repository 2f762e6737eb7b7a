"""Start-up latency: the command line and the ONNX policy path, against importing torch.

Each figure is the median wall time of ``--repeat`` fresh Python processes: ``fusionservo
--help``, a usage error (``fusionservo servo`` without arguments), ``import fusionservo.policy``,
and loading plus calling an exported ONNX policy (a tiny one trained here first) — beside
``python -c "import torch"`` in the same run, the cost every one of them paid before the layout
of issue 10. Targets: CLI ≤ 0.5 s; the policy path without torch.

    python bench/bench_start.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def wall(cmd: list[str], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, capture_output=True, check=False)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def tiny_policy(folder: Path) -> Path:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_learning_fixtures import make_dataset

    from fusionservo.learn.export import export
    from fusionservo.learn.train import train

    ds = make_dataset(folder / "ds", n=8, size=32)
    run = train({"data": ds.root, "out": folder / "run", "preset": "cpu", "arch": "ribeiro", "input_size": 32,
                 "batch_size": 8, "epochs": 1, "train_pairs_per_epoch": 8, "val_pairs": 8, "progress": False})
    return export(run, "onnx")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    cli = shutil.which("fusionservo") or "fusionservo"
    folder = Path(tempfile.mkdtemp())
    policy = tiny_policy(folder)
    run_policy = ("import numpy as np; from fusionservo.policy import load_policy; p = load_policy(%r); "
                  "h, w = p.image_size; p(np.zeros((h, w, 3), np.uint8), np.zeros((h, w, 3), np.uint8)); "
                  "import sys; assert 'torch' not in sys.modules" % str(policy))
    rows = {
        "import torch (reference)": [sys.executable, "-c", "import torch"],
        "fusionservo --help": [cli, "--help"],
        "fusionservo servo (usage error)": [cli, "servo"],
        "import fusionservo.policy": [sys.executable, "-c", "import fusionservo.policy"],
        "load + call an ONNX policy": [sys.executable, "-c", run_policy],
    }
    times = {name: wall(cmd, args.repeat) for name, cmd in rows.items()}
    ref = times["import torch (reference)"]
    for name, t in times.items():
        print(f"{name:<34} {t:6.3f} s   {t / ref:5.2f}× import torch")
    shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
