"""Training throughput on this machine: fp32 NCHW against bf16 autocast + channels-last, the
narrow trunks against ResNet-18, and the on-the-fly pair renderer against the training step it feeds.

Prints samples/s of a ResNet-18 training step (8 input channels = SURF fusion, batch 32, Adam)
at each input size, for fp32 NCHW and bf16 channels-last, their ratio; the fp32 rate of
``resnet18-half`` at 112 and ``resnet18-quarter`` at 96 (the ``servo`` preset's trunk) against
ResNet-18 at 112 (``--channels`` input channels, default 8); and the rate at which :class:`~fusionservo.data.fresh_pairs.FreshPairs`
renders and fuses pairs (without maps, and with SURF maps), resized to 96 for the network.
Reference and candidate run in the same process.

    python bench/bench_train.py [--sizes 112,96] [--steps 12] [--channels 8]
"""

from __future__ import annotations

import argparse
import contextlib
import time

import torch

from fusionservo.data.fresh_pairs import FreshPairs
from fusionservo.data.sampler import PoseSampler
from fusionservo.data.scene import Scene
from fusionservo.models import build


def step_rate(size: int, bf16: bool, steps: int, batch: int = 32, arch: str = "resnet18", channels: int = 8) -> float:
    torch.manual_seed(0)
    net = build(arch, channels, input_size=size)
    x = torch.rand(batch, channels, 227, 227)
    y = torch.randn(batch, 6)
    if bf16:
        net, x = net.to(memory_format=torch.channels_last), x.contiguous(memory_format=torch.channels_last)
    opt = torch.optim.Adam(net.parameters(), 1e-3, fused=True)
    ctx = (lambda: torch.autocast("cpu", dtype=torch.bfloat16)) if bf16 else contextlib.nullcontext
    net.train()
    for i in range(steps + 2):
        if i == 2:
            t0 = time.perf_counter()
        with ctx():
            out = net(x, standardized=True)
        loss = (out.float() - y).pow(2).mean().sqrt()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return steps * batch / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="112,96")
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--channels", type=int, default=8, help="input channels of the trunk comparison (6: no fusion)")
    args = ap.parse_args()
    torch.set_num_threads(torch.get_num_threads())
    for size in (int(s) for s in args.sizes.split(",")):
        fp32, bf16 = step_rate(size, False, args.steps), step_rate(size, True, args.steps)
        print(f"ResNet-18 8 ch, input {size}: fp32 NCHW {fp32:.1f} samples/s, bf16 channels-last {bf16:.1f} "
              f"samples/s: {bf16 / fp32:.2f}×")
    reference = step_rate(112, False, args.steps, channels=args.channels)
    for arch, size in (("resnet18-half", 112), ("resnet18-quarter", 96)):
        rate = step_rate(size, False, args.steps, arch=arch, channels=args.channels)
        print(f"{arch} {args.channels} ch, input {size}, fp32: {rate:.1f} samples/s against ResNet-18 at 112 "
              f"{reference:.1f}: {rate / reference:.2f}×")
    scene = Scene.load("builtin:coffee", 227)
    from fusionservo.maps import MapSpec

    surf = {**MapSpec("surf").canonical().to_dict(), "name": "surf", "channels": 1}
    for name, specs in (("no maps", []), ("SURF maps", [surf])):
        data = FreshPairs(scene, PoseSampler(), 256, seed=0, epoch=0, lam=0.25, map_specs=specs, input_size=96)
        t0 = time.perf_counter()
        for k in range(len(data)):
            data[k]
        print(f"FreshPairs, 227×227 resized to 96, {name}: {len(data) / (time.perf_counter() - t0):.0f} pairs/s")


if __name__ == "__main__":
    main()
