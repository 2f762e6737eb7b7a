"""Evaluating a trained pose network against the demonstrations' ground truth (seed 002 §VII.C):
``fusionservo se3 evaluate --run RUN`` → ``RUN/eval/metrics.json`` and ``RUN/eval/trajectories.png``.

The estimate of frame t in the world is ``ĝ_wo = g_wc·exp(ξ̂^c_t)`` (eq. 10); ``E_pos`` and
``E_ori`` are the RMS over all frames of the position error and of the rotation angle between
``ĝ_wo`` and the true ``wTo`` — seed 002's measure. The self-supervised losses fix the pose only
up to a constant change of object frame (photometric and depth terms see ``g_{t+1}·g_t⁻¹``; the
volume term only keeps the origin inside the object), so the metrics also give the errors after
the one constant offset ``T`` that best fits ``ĝ_wo ≈ wTo·T`` over all frames (chordal mean of
``wTo⁻¹·ĝ_wo``): ``aligned_e_pos_m``, ``aligned_e_ori_rad``. A run started from accumulated pair
motions (``init="motion"``) also gets their errors, Table I's first row: ``accumulated_motion``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .. import geometry as g
from .._io import write_text_atomic
from ..data.demos import load_demos
from .lie import se3_exp
from .train import load_se3_run, predict, resized_frames, rms_errors


def best_offset(estimated: np.ndarray, true: np.ndarray) -> np.ndarray:
    """The constant ``T`` (4×4) closest to ``wTo⁻¹·ĝ_wo`` over the frames: the rotation nearest the
    mean of their rotations (SVD), the mean of their translations."""
    return g.chordal_mean(np.linalg.inv(true) @ estimated)


def evaluate_se3(run: str | os.PathLike, demos: str | os.PathLike | None = None) -> dict:
    """Metrics of the run's network on its demonstrations (or ``demos``), written under ``RUN/eval``."""
    import torch

    run = Path(run)
    meta, model = load_se3_run(run)
    d = load_demos(demos or meta["config"]["demos"])
    frames, _ = resized_frames(d, tuple(meta["config"]["input_size"]))
    est, true, per_demo = [], [], []
    for f in frames:
        xi = predict(model, f)
        world = f["g_wc"] @ se3_exp(torch.tensor(xi)).numpy()
        est.append(world)
        true.append(f["wTo"])
        per_demo.append(dict(zip(("e_pos_m", "e_ori_rad"), rms_errors(world, f["wTo"]))))
    est_all, true_all = np.concatenate(est), np.concatenate(true)
    e_pos, e_ori = rms_errors(est_all, true_all)
    T = best_offset(est_all, true_all)
    a_pos, a_ori = rms_errors(est_all, true_all @ T)
    starts = run / "motion_poses.npz"
    if starts.is_file():  # Table I's first row: the accumulated pair motions the run started from
        with np.load(starts) as z:
            acc = np.concatenate([f["g_wc"] @ z[f"demo_{k}"] for k, f in enumerate(frames)])
        a, b = rms_errors(acc, true_all), rms_errors(acc, true_all @ best_offset(acc, true_all))
        accumulated = dict(zip(("e_pos_m", "e_ori_rad", "aligned_e_pos_m", "aligned_e_ori_rad"), (*a, *b)))
    motion = [g.se3_log(np.linalg.inv(t[:-1]) @ t[1:]) for t in true]
    metrics = {"task": d.meta["task"], "mode": meta["mode"], "frames": int(len(est_all)), "e_pos_m": e_pos, "e_ori_rad": e_ori,
               "aligned_e_pos_m": a_pos, "aligned_e_ori_rad": a_ori, "offset": T.tolist(), "demos": per_demo,
               "accumulated_motion": accumulated if starts.is_file() else None,
               "total_motion": {"translation_m": float(sum(np.linalg.norm(np.diff(t[:, :3, 3], axis=0), axis=1).sum() for t in true)),
                                "rotation_rad": float(sum(np.linalg.norm(m[:, 3:], axis=1).sum() for m in motion))}}
    out = run / "eval"
    out.mkdir(exist_ok=True)
    write_text_atomic(out / "metrics.json", json.dumps(metrics, indent=2))
    _plot(out / "trajectories.png", est, true, d.meta["task"])
    return metrics


def _plot(path: Path, est: list, true: list, task: str) -> None:
    """Seed 002 Fig. 4's right half: each world twist component of ``ĝ_wo`` against the truth, per demonstration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(6, len(est), figsize=(4 * len(est), 9), sharex="col", squeeze=False)
    names = ["v_x", "v_y", "v_z", "ω_x", "ω_y", "ω_z"]
    for k, (e, t) in enumerate(zip(est, true)):
        xe, xt = g.se3_log(e), g.se3_log(t)
        for i in range(6):
            ax = axes[i, k]
            ax.plot(xt[:, i], "k-", lw=1, label="true")
            ax.plot(xe[:, i], "C1-", lw=1, label="estimated")
            if k == 0:
                ax.set_ylabel(f"ξʷ {names[i]}")
        axes[0, k].set_title(f"{task}, demonstration {k}")
        axes[-1, k].set_xlabel("frame")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
