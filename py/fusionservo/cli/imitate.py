"""``fusionservo imitate``: the UR5 imitates the demonstrations' nominal object trajectory (seed 002 §VII.D)."""

from __future__ import annotations

import argparse
import json


def _imitate(args: argparse.Namespace) -> int:
    from ..imitation import imitate

    s = imitate(args.demos, args.out, model=args.model, overwrite=args.overwrite)
    print(json.dumps({k: s[k] for k in ("source", "steps", "tracked", "stop", "errors", "final")}, indent=2))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Adds ``imitate``."""
    p = subparsers.add_parser("imitate", help="seed 002: learn the nominal object trajectory of demonstrations and track it with the UR5")
    p.add_argument("--demos", required=True, help="demonstrations folder (from `fusionservo demos`)")
    p.add_argument("--model", help="se3 run (from `fusionservo se3 train`) whose object estimates are imitated, open loop; "
                                   "without it the ground-truth object poses are imitated")
    p.add_argument("--out", required=True, help="output folder: summary.json, trajectory.npz, object_pose.png, joints.png")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier imitation in --out")
    p.set_defaults(func=_imitate)
