"""Table I's accumulated-motion rows of one demonstrations folder (issue 14), self-supervised and
with the end poses known, for several pose-graph weightings, from one solve of the pair motions:

    python scripts/se3_accumulated_rows.py --demos DIR [--size 64 144] [--huber none 1.0 ...]
        [--loss photometric|point-cloud] [--gaps 1 2 4 8]

Solves each demonstration's pair motions once (:func:`fusionservo.se3.relative_motion.motion_edges`,
the frames resized as the ``cpu`` preset's training does), then prints, as JSON per row, E_pos and
E_ori (RMS over all frames, world frame, against the stored ground truth), the same after the
best constant offset, and per demonstration. ``none`` is plain least squares; the default Huber
threshold is ``relative_motion.HUBER``. ``--loss point-cloud`` solves the pairs on the masked point
clouds alone (Table I's second row, SE3-Pose-Net-like); ``--gaps`` are the pose graph's spans.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from fusionservo.data.demos import load_demos
from fusionservo.se3.evaluate import best_offset
from fusionservo.se3.relative_motion import PAIR_LOSSES, motion_edges, poses_from_edges
from fusionservo.se3.train import resized_frames, rms_errors


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--demos", required=True, help="demonstrations folder (from `fusionservo demos`)")
    p.add_argument("--size", type=int, nargs=2, default=[64, 144], metavar=("H", "W"), help="frame size of the pair motions")
    p.add_argument("--huber", nargs="+", default=["none", "1.0"], help="pose-graph weightings: none or a Huber threshold")
    p.add_argument("--loss", choices=PAIR_LOSSES, default="photometric", help="what each pair's motion minimizes")
    p.add_argument("--gaps", type=int, nargs="+", default=[1, 2, 4, 8], help="the pose graph's spans in frames, rising from 1")
    args = p.parse_args()
    frames, K = resized_frames(load_demos(args.demos), tuple(args.size))
    edges = [motion_edges(f["rgb"], f["depth"], f["mask"], K, tuple(args.gaps), loss=args.loss) for f in frames]
    for known in (False, True):
        for h in args.huber:
            huber = None if h == "none" else float(h)
            world, per = [], []
            for f, e in zip(frames, edges):
                ends = tuple(np.linalg.inv(f["g_wc"]) @ f["wTo"][[0, -1]]) if known else None
                w = f["g_wc"] @ poses_from_edges(e, f["depth"], f["mask"], K, f["g_wc"], ends=ends, huber=huber)
                world.append(w)
                per.append(rms_errors(w, f["wTo"]))
            W, T = np.concatenate(world), np.concatenate([f["wTo"] for f in frames])
            print(json.dumps({"row": "semi (end poses known)" if known else "self", "loss": args.loss, "gaps": args.gaps, "huber": huber, "e_pos_m": rms_errors(W, T)[0],
                              "e_ori_rad": rms_errors(W, T)[1], "aligned": rms_errors(W, T @ best_offset(W, T)), "demos": per}),
                  flush=True)


if __name__ == "__main__":
    main()
