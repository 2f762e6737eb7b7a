"""Where learned policies' command jitter comes from: each policy evaluated open loop along smooth
PBVS trajectories, next to how much its inputs change from one step to the next.

    python bench/policy_jitter.py POLICY.onnx [POLICY.onnx ...] [--episodes 10] [--steps 250] [--map-smoothing 0.8]

PBVS (ground truth, λ = 0.25) servos the UR5 from held-out starts (seed 1000); along each
trajectory every policy is asked for the twist at every step, so all of them see the same
smoothly changing views and none of them steers. Printed per policy (summed over the six
channels, mean per episode): the total variation of its commands and the sign changes of
their step-to-step differences (a smooth curve has few), beside PBVS's own. Printed for the
inputs: the mean absolute step-to-step change of the image and of the SURF point map, each
relative to its mean value, and the fraction of SURF keypoints of one step with no keypoint
within 1 px at the next (keypoint turnover; the camera moves well under 1 px per step here).
With ``--map-smoothing α`` every policy is also evaluated with its current maps averaged over
time (``PolicyController(map_smoothing=α)``), so both rows come from the same views.
"""

from __future__ import annotations

import argparse

import numpy as np

from fusionservo.maps import point_maps, surf_keypoints
from fusionservo._io import rgb_to_grey as to_gray
from fusionservo.policy import load_policy
from fusionservo.loop.report import legend_labels
from fusionservo.data.scene import Scene
from fusionservo.loop.servo import LoopSettings, PolicyController, run_episodes, start_poses


def roughness(twists: np.ndarray) -> tuple[float, float]:
    """(total variation, sign changes of the first difference), summed over channels."""
    d = np.diff(twists, axis=0)
    flips = np.sum(np.signbit(d[1:]) != np.signbit(d[:-1]), axis=0)
    return float(np.abs(d).sum()), float(flips.sum())


def turnover(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of keypoints in ``a`` (N×5) with none of ``b`` within 1 px."""
    if len(a) == 0:
        return 0.0
    if len(b) == 0:
        return 1.0
    dist = np.linalg.norm(a[:, None, :2] - b[None, :, :2], axis=2).min(axis=1)
    return float(np.mean(dist > 1.0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="+", help="exported policy files (.onnx / .pt)")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--steps", type=int, default=250)
    ap.add_argument("--map-smoothing", type=float, default=0.0)
    args = ap.parse_args()
    scene = Scene.load("builtin:coffee", 227)
    runs = run_episodes(scene, "pbvs", start_poses(scene, args.episodes, 1000), lam=0.25,
                        settings=LoopSettings(max_steps=args.steps))
    controllers = {p: PolicyController(load_policy(p), p) for p in args.policies}
    if args.map_smoothing > 0:
        controllers.update({f"{p} (maps averaged, α = {args.map_smoothing})":
                            PolicyController(load_policy(p), p, args.map_smoothing) for p in args.policies})
    rough = {name: [] for name in ["pbvs", *controllers]}
    image_change, map_change, kp_turnover = [], [], []
    for r in runs:
        views = scene.render(r.poses)
        rough["pbvs"].append(roughness(r.commanded_twist[1:]))
        for name, c in controllers.items():
            c.reset()
            rough[name].append(roughness(np.array([c(v, r.desired_image) for v in views])))
        maps = point_maps(views).astype(np.float64)
        v = views.astype(np.float64)
        image_change.append(np.abs(np.diff(v, axis=0)).mean() / v.mean())
        map_change.append(np.abs(np.diff(maps, axis=0)).mean() / maps.mean())
        kps = [surf_keypoints(to_gray(x)) for x in views]
        kp_turnover.append(np.mean([turnover(a, b) for a, b in zip(kps[:-1], kps[1:])]))
    print(f"open loop along {len(runs)} PBVS trajectories of up to {args.steps} steps (UR5, 227×227):")
    print(f"  {'commands of':<60}{'total variation':>16}{'sign changes of Δ':>19}")
    label = legend_labels(list(rough))
    for name, vals in rough.items():
        tv, flips = np.mean(vals, axis=0)
        print(f"  {label[name][-60:]:<60}{tv:16.3f}{flips:19.1f}")
    print("inputs, mean step-to-step change:")
    print(f"  image |ΔI| / mean I              {np.mean(image_change):.4f}")
    print(f"  SURF point map |ΔA| / mean A     {np.mean(map_change):.4f}")
    print(f"  SURF keypoint turnover per step  {np.mean(kp_turnover):.3f}")


if __name__ == "__main__":
    main()
