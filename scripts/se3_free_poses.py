"""Diagnostic of seed 002's objective without a network (issue 14): one free pose per frame of one
demonstration, optimized with the motion losses (photometric + depth consistency on the sensor
depth, eqs. 5–6) and the volume loss (eqs. 7–9), from the true poses or from one constant pose.

    python scripts/se3_free_poses.py --demos DIR [--demo 0] [--start truth|constant] [--steps 600] [--lr 1e-3]

Prints the pose errors against the truth, the rotation between frames 10 apart (predicted and
true) and the loss terms on 20 fixed batches at the end and at the true poses, as JSON. The frames
are resized to the ``cpu`` preset's input size, as training does.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from fusionservo import geometry as g
from fusionservo.data.demos import load_demos
from fusionservo.se3.lie import se3_exp, so3_log, twist_of
from fusionservo.se3.losses import volume_box, volume_loss
from fusionservo.se3.objective import LossWeights
from fusionservo.se3.train import _pairs, resized_frames, resolve, rms_errors
from fusionservo.se3.warp import pair_losses


def terms(params: torch.Tensor, frame: dict, pairs: np.ndarray, K: torch.Tensor, rows: np.ndarray) -> torch.Tensor:
    """``(photo, consis, volume)`` of the pairs ``rows`` with poses ``params`` (N×6: t, ω)."""
    rgb, depth, mask = frame["rgb_t"], frame["depth_t"], frame["mask_t"]
    a, b = torch.tensor(pairs[rows, 1]), torch.tensor(pairs[rows, 2])
    G = se3_exp(twist_of(params[:, :3], params[:, 3:]))
    photo, consis = pair_losses((rgb[a], rgb[b]), (depth[a], depth[b]), (mask[a], mask[b]), (G[a], G[b]), K)
    margin = LossWeights().margin
    vol = sum(volume_loss(G[i][:, :3, 3], *volume_box(depth[i], mask[i], K, margin)) for i in (a, b))
    return torch.stack([photo, consis, vol])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demos", required=True, help="demonstrations folder (fusionservo demos)")
    ap.add_argument("--demo", type=int, default=0, help="which demonstration (default 0)")
    ap.add_argument("--start", choices=["truth", "constant"], default="constant",
                    help="poses start at the truth or all at one pose 1 m ahead, like the network's head (default)")
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    args = ap.parse_args()
    cfg = resolve({"demos": args.demos, "out": "-"})
    torch.manual_seed(0)
    frames, K = resized_frames(load_demos(args.demos), tuple(cfg["input_size"]))
    f = frames[args.demo]
    f.update(rgb_t=torch.tensor(f["rgb"]).permute(0, 3, 1, 2).float() / 255, depth_t=torch.tensor(f["depth"]).float(),
             mask_t=torch.tensor(f["mask"]))
    K = torch.tensor(K, dtype=torch.float32)
    true = np.linalg.inv(f["g_wc"]) @ f["wTo"]
    truth = torch.cat([torch.tensor(true[:, :3, 3]), so3_log(torch.tensor(true[:, :3, :3]))], 1).float()
    params = truth.clone() if args.start == "truth" else torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]).repeat(len(true), 1)
    params.requires_grad_(True)
    pairs = _pairs([f])
    weights = torch.tensor([1.0, 10.0, 100.0])  # the default photo, consis and volume weights
    opt = torch.optim.Adam([params], args.lr)
    rng = np.random.default_rng(0)
    for _ in range(args.steps):
        loss = (weights * terms(params, f, pairs, K, rng.choice(len(pairs), 16))).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    fixed = [np.random.default_rng(1).choice(len(pairs), 16) for _ in range(20)]
    with torch.no_grad():
        at = lambda p: np.mean([terms(p, f, pairs, K, r).numpy() for r in fixed], 0).round(4).tolist()  # noqa: E731
        end, at_truth = at(params), at(truth)
        G = se3_exp(twist_of(params[:, :3], params[:, 3:])).double().numpy()
    apart = lambda T: float(np.linalg.norm(g.so3_log(np.swapaxes(T[:-10, :3, :3], 1, 2) @ T[10:, :3, :3]), axis=1).mean())  # noqa: E731
    e_pos, e_ori = rms_errors(G, true)
    print(json.dumps({"start": args.start, "steps": args.steps, "lr": args.lr, "frames": len(true), "e_pos_m": e_pos,
                      "e_ori_rad": e_ori, "rotation_10_frames_apart_rad": apart(G), "true_rotation_10_frames_apart_rad": apart(true),
                      "terms_photo_consis_volume": end, "terms_at_the_truth": at_truth}))


if __name__ == "__main__":
    main()
