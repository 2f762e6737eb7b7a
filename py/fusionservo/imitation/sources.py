"""The demonstrations' object trajectories in the world frame: ground truth or the se(3) network's."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..data.demos import Demonstrations


def ground_truth(demos: Demonstrations) -> list[np.ndarray]:
    """Per demonstration, ``N_k×4×4`` the manipulated object's true ``wTo`` (object 0)."""
    return [np.asarray(d.object_poses[:, 0], dtype=np.float64) for d in demos.demos]


def network_estimates(demos: Demonstrations, run: str | os.PathLike) -> list[np.ndarray]:
    """Per demonstration, ``N_k×4×4`` the se(3) network's ``ĝ_wo = g_wc·exp(ξ̂^c)`` from each frame
    (``g_wc = g_wr·g_rc``, seed 002 eq. 10), open loop: no ground truth enters."""
    from .. import geometry as g
    from ..se3.train import load_se3_run, predict, resized_frames

    meta, model = load_se3_run(run)
    frames, _ = resized_frames(demos, tuple(meta["config"]["input_size"]))
    return [f["g_wc"] @ g.se3_exp(predict(model, f)) for f in frames]


def motion_estimates(demos: Demonstrations, run: str | os.PathLike) -> list[np.ndarray]:
    """Per demonstration, ``N_k×4×4`` the se(3) run's accumulated pair motions with their pose graph
    (``RUN/motion_poses.npz``, the start its network regressed onto, Table I's first row) moved to
    the world, ``g_wc·g_co``: offline estimates from the whole video, no ground truth."""
    path = Path(run) / "motion_poses.npz"
    if not path.is_file():
        raise ValueError(f"{path} not found: the accumulated motions exist only for a run trained with init='motion'")
    with np.load(path) as z:
        out = [d.g_wc @ z[f"demo_{k}"] for k, d in enumerate(demos.demos)]
    for k, (o, d) in enumerate(zip(out, demos.demos)):
        if len(o) != len(d.left):
            raise ValueError(f"{path} holds {len(o)} poses for demonstration {k}, which has {len(d.left)} frames: "
                             "the run was trained on other demonstrations")
    return out
