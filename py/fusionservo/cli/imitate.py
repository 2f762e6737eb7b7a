"""``fusionservo imitate``: the UR5 imitates the demonstrations' nominal object trajectory (seed 002 §VII.D)."""

from __future__ import annotations

import argparse
import json


def _imitate(args: argparse.Namespace) -> int:
    from ..imitation import Workcell, imitate

    workcell = None
    if args.grasp_error is not None:
        import numpy as np

        from .. import geometry as g

        x, y, z, *angles = args.grasp_error
        workcell = Workcell(grasp_error=g.pose_to_matrix(np.array([x, y, z, *np.radians(angles)])))
    s = imitate(args.demos, args.out, model=args.model, estimates=args.estimates, closed_loop=args.closed_loop, watcher=args.watcher,
                workcell=workcell, support=not args.no_support, overwrite=args.overwrite, image_every=args.image_every)
    print(json.dumps({k: s.get(k) for k in ("source", "loop", "support", "steps", "tracked", "stop", "errors", "final", "duration_s",
                                            "grasp")},
                     indent=2))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Adds ``imitate``."""
    p = subparsers.add_parser("imitate", help="seed 002: learn the nominal object trajectory of demonstrations and track it with the UR5")
    p.add_argument("--demos", required=True, help="demonstrations folder (from `fusionservo demos`)")
    p.add_argument("--model", help="se3 run (from `fusionservo se3 train`) whose object estimates are imitated; "
                                   "without it the ground-truth object poses are imitated")
    p.add_argument("--estimates", choices=("network", "motion"), default="network",
                   help="with --model: its network's per-frame estimates (default) or the accumulated pair motions it started from")
    p.add_argument("--closed-loop", action="store_true",
                   help="with --model: correct the grasp during the motion from the network's estimates of the held object")
    p.add_argument("--watcher", type=int, default=0, help="which demonstration's camera watches the imitation (default 0)")
    p.add_argument("--grasp-error", type=float, nargs=6, metavar=("X", "Y", "Z", "ROLL", "PITCH", "YAW"),
                   help="simulate a hold off the assumed grasp by this (metres, degrees; roll-pitch-yaw)")
    p.add_argument("--no-support", action="store_true",
                   help="track the nominal as learned, even where it puts the object into the table (default: lift it onto the table)")
    p.add_argument("--image-every", type=int, default=1, help="log every N-th camera frame in episode.mcap (default 1)")
    p.add_argument("--out", required=True, help="output folder: summary.json, trajectory.npz, episode.mcap, object_pose.png, joints.png")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier imitation in --out")
    p.set_defaults(func=_imitate)
