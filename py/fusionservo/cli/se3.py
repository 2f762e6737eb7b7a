"""``fusionservo se3 train|evaluate|export``: seed 002's pose network on a demonstrations folder."""

from __future__ import annotations

import argparse
import json


def _train(args: argparse.Namespace) -> int:
    from ..se3.train import train_se3

    config = {"demos": args.demos, "out": args.out, "mode": args.mode, "preset": args.preset, "seed": args.seed,
              "warp_depth": args.warp_depth,
              "max_gap": args.max_gap, "init": args.init, "resume": args.resume, "progress": not args.quiet}
    for key in ("epochs", "lr", "batch_size", "init_epochs", "init_steps", "augment_deg", "lr_schedule", "head", "inputs", "rotation", "crop",
                "pair_sampling", "motion_size"):
        if getattr(args, key) is not None:
            config[key] = getattr(args, key)
    run = train_se3(config)
    print(json.dumps({"run": str(run), "metrics": str(run / "metrics.csv"), "model": str(run / "model.pt")}, indent=2))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from ..se3.evaluate import evaluate_se3

    m = evaluate_se3(args.run, args.demos)
    print(json.dumps({k: m[k] for k in ("task", "mode", "frames", "e_pos_m", "e_ori_rad", "aligned_e_pos_m",
                                        "aligned_e_ori_rad", "accumulated_motion", "total_motion")}, indent=2))
    return 0


def _export(args: argparse.Namespace) -> int:
    from ..se3.export import export_se3

    path = export_se3(args.run, args.out)
    print(json.dumps({"model": str(path), "sidecar": str(path) + ".json"}, indent=2))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Adds ``se3`` with its ``train`` and ``evaluate`` commands."""
    from ..se3.presets import PRESETS

    se3 = subparsers.add_parser("se3", help="seed 002: learn an object's 6-D pose from RGB-D demonstrations without labels")
    sub = se3.add_subparsers(dest="se3_command", required=True, metavar="{train,evaluate,export}")
    tr = sub.add_parser("train", help="train the pose network (U-Net + pose head) on a demonstrations folder")
    tr.add_argument("--demos", required=True, help="demonstrations folder (from `fusionservo demos`)")
    tr.add_argument("--mode", choices=["self", "semi", "supervised"], default="self",
                    help="self: fully self-supervised; semi: + the end poses of each demonstration; supervised: every "
                         "frame's true pose, the control that shows what the network can learn (default self)")
    tr.add_argument("--preset", choices=tuple(PRESETS), default="cpu", help="cpu: ≤ 20 min on 2 cores (default); paper: GPU-sized")
    tr.add_argument("--head", choices=["twist", "pose", "anchored"],
                    help="anchored (default): the rotation and the origin's offset from the mask's depth centroid (needs "
                         "--inputs rgbdm); pose: t and the rotation; twist: the last layer outputs ξ (the seed's)")
    tr.add_argument("--rotation", choices=["vector", "6d"],
                    help="how the pose and anchored heads output the rotation: two vectors orthonormalized (6d, default: "
                         "continuous over full turns, Zhou et al. 2019) or a rotation vector")
    tr.add_argument("--inputs", choices=["rgbd", "rgbdm"],
                    help="the network's input channels: rgbdm (default), RGB-D + the object's mask, or rgbd (the seed's)")
    tr.add_argument("--crop", type=int,
                    help="side in pixels of an object window centred on the mask, with its own encoder beside the "
                         "U-Net's bottleneck (a multiple of 8; default 32 with --inputs rgbdm, 0: none)")
    tr.add_argument("--pair-sampling", choices=["uniform", "motion"],
                    help="motion (default with the motion start): pairs drawn in proportion to the object's motion between "
                         "them in the start's targets, so rests are drawn less; uniform: every pair as likely (the seed's)")
    tr.add_argument("--warp-depth", choices=["completed", "sensor"], default="completed",
                    help="depth back-projected in the warp: the network's completed one (the seed's, default) or the sensor's")
    tr.add_argument("--max-gap", type=int, default=1,
                    help="pairs (t, t+k) for k up to this many frames (default 1: the seed's consecutive frames)")
    tr.add_argument("--init", choices=["motion", "none"], default="motion",
                    help="motion: the first --init-epochs fit the poses accumulated from pair motions solved on the seed's "
                         "losses (no labels; default); none: the seed's start, one constant pose, and the seed's objective")
    tr.add_argument("--init-epochs", type=int, help="epochs of the motion start, then the mode's objective (default: every epoch)")
    tr.add_argument("--init-steps", type=int, help="Adam steps per pair motion of the motion start (default 300)")
    tr.add_argument("--motion-size", type=int, nargs=2, metavar=("H", "W"),
                    help="frame size the motion start solves its pair motions at (default: the network's input size); "
                         "96 224 on the sweeper, whose handle covers about 115 pixels at 64×144")
    tr.add_argument("--augment-deg", type=float,
                    help="during the motion start, turn each pair's camera at random by up to this many degrees, its targets "
                         "with it (default 0: no augmentation)")
    tr.add_argument("--lr-schedule", choices=["constant", "cosine"], help="Adam's rate: decayed to 0 by a half cosine over the "
                                                                          "epochs (default) or constant")
    tr.add_argument("--epochs", type=int, help="epochs (default: the preset's)")
    tr.add_argument("--lr", type=float, help="Adam learning rate (default: the preset's)")
    tr.add_argument("--batch-size", type=int, help="pairs per step (default: the preset's)")
    tr.add_argument("--seed", type=int, default=0, help="seed of the weights and the pair order (default 0)")
    tr.add_argument("--resume", action="store_true", help="continue the run in --out from its last epoch")
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.add_argument("--out", required=True, help="run folder")
    tr.set_defaults(func=_train)
    ev = sub.add_parser("evaluate", help="E_pos and E_ori against the ground truth → RUN/eval/metrics.json")
    ev.add_argument("--run", required=True, help="run folder (from `fusionservo se3 train`)")
    ev.add_argument("--demos", help="demonstrations to evaluate on (default: the ones the run trained on)")
    ev.set_defaults(func=_evaluate)
    ex = sub.add_parser("export", help="the pose estimator (encoder + head) as ONNX for onnxruntime → RUN/export/pose.onnx")
    ex.add_argument("--run", required=True, help="run folder (from `fusionservo se3 train`)")
    ex.add_argument("--out", help="output file, ending in .onnx (default RUN/export/pose.onnx)")
    ex.set_defaults(func=_export)
