"""Benchmark: DataLoader throughput vs what a ResNet-18 training step consumes, same run.

    python bench/bench_dataloader.py [--data DIR] [--workers 2] [--batch 64] [--samples 4096]

Without ``--data`` a 600-image 227×227 dataset is generated in a temporary folder first. The
loader side iterates ``--samples`` training pairs with ``--workers`` workers; the model side
times SGD steps (forward, RMSE loss, backward, Adam) of a 6-channel ResNet-18 on CPU batches of
32. Target: loader samples/s ≥ 5 × training samples/s.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import torch
import torchvision
from torch.utils.data import DataLoader

from fusionservo.data.dataset import generate, load
from fusionservo.data.torch_data import PairDataset


def loader_rate(data, workers: int, batch: int, samples: int) -> float:
    ds = PairDataset(data, "train")
    loader = DataLoader(ds, batch_size=batch, shuffle=True, num_workers=workers, persistent_workers=False,
                        generator=torch.Generator().manual_seed(0))
    it = iter(loader)
    next(it)  # worker start-up is not throughput
    seen, t0 = 0, time.perf_counter()
    for x, _ in it:
        seen += len(x)
        if seen >= samples:
            break
    return seen / (time.perf_counter() - t0)


def training_rate(size: tuple[int, int], batch: int = 32, steps: int = 4) -> float:
    model = torchvision.models.resnet18(weights=None, num_classes=6)
    model.conv1 = torch.nn.Conv2d(6, 64, 7, 2, 3, bias=False)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4, weight_decay=1e-3)
    x, y = torch.rand(batch, 6, *size), torch.randn(batch, 6)

    def step():
        opt.zero_grad()
        loss = torch.sqrt(torch.nn.functional.mse_loss(model(x), y))
        loss.backward()
        opt.step()

    step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return batch * steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--samples", type=int, default=4096)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = load(args.data) if args.data else generate(os.path.join(tmp, "ds"), n=600, progress=False)
        load_rate = loader_rate(data, args.workers, args.batch, args.samples)
        train_rate = training_rate(data.image_size)
    result = {"loader_samples_per_s": load_rate, "train_samples_per_s": train_rate, "ratio": load_rate / train_rate,
              "workers": args.workers, "torch_threads": torch.get_num_threads(), "image_size": list(data.image_size)}
    print(f"DataLoader ({args.workers} workers): {load_rate:.0f} samples/s; ResNet-18 training step: "
          f"{train_rate:.1f} samples/s; ratio {load_rate / train_rate:.1f}× (target ≥ 5×)")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
