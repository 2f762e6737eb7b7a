"""Evaluating a trained pose network against the demonstrations' ground truth (seed 002 §VII.C):
``fusionservo se3 evaluate --run RUN`` → ``RUN/eval/metrics.json`` and three figures like seed
002's: ``trajectories.png`` (Fig. 4, right: each world twist component over time),
``trajectories_3d.png`` (Fig. 4, left: the object's path in the world) and ``axes.png`` (Fig. 3:
the estimated object axes drawn on frames, beside the true ones).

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
from .._plots import pyplot, save_figure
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
    _plot_paths(out / "trajectories_3d.png", est, true, d.meta["task"])
    _plot_axes(out / "axes.png", d, est)
    return metrics


def _plot(path: Path, est: list, true: list, task: str) -> None:
    """Seed 002 Fig. 4's right half: each world twist component of ``ĝ_wo`` against the truth, per demonstration."""
    plt = pyplot()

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
    save_figure(fig, path, 90)


#: Length (m) of the object axes drawn by :func:`_plot_axes`, how many frames per demonstration,
#: and the least width (px) of each zoomed panel.
AXIS_LENGTH, AXES_FRAMES, ZOOM_PX = 0.08, 4, 90


def project_axes(cTo: np.ndarray, K: np.ndarray, length: float = AXIS_LENGTH) -> np.ndarray | None:
    """Pixels ``(4, 2)`` of the object frame's origin and of its x, y and z axis tips (``length``
    metres) seen by a pinhole camera ``K`` at pose ``cTo``; None when any is behind the camera."""
    X = cTo[:3, :3] @ np.vstack([np.zeros(3), length * np.eye(3)]).T + cTo[:3, 3:4]
    if (X[2] <= 1e-6).any():
        return None
    uv = K @ (X / X[2])
    return uv[:2].T


def _plot_axes(path: Path, d, est: list) -> None:
    """Seed 002 Fig. 3: the estimated object axes (x red, y green, z blue; solid) and the true ones
    (dashed) on :data:`AXES_FRAMES` evenly spaced left images of each demonstration."""
    plt = pyplot()
    from matplotlib import patheffects

    h, w = d.meta["size"]
    fig, axes = plt.subplots(len(est), AXES_FRAMES, figsize=(2.6 * AXES_FRAMES, 2.8 * len(est) + 0.4), squeeze=False)
    for k, (demo, e) in enumerate(zip(d.demos, est)):
        inv = np.linalg.inv(demo.g_wc)
        for col, t in enumerate(np.linspace(0, len(e) - 1, AXES_FRAMES + 2)[1:-1].round().astype(int)):
            ax = axes[k, col]
            ax.imshow(np.asarray(demo.left[t]))
            drawn = []
            for pose, lw, style in ((demo.object_poses[t, 0], 1.5, "--"), (e[t], 2.5, "-")):
                uv = project_axes(inv @ pose, d.K)
                if uv is None:
                    continue
                drawn.append(uv)
                for i, colour in enumerate(("red", "lime", "blue")):  # a white edge to stand out on the textures
                    ax.plot(uv[[0, i + 1], 0], uv[[0, i + 1], 1], style, color=colour, lw=lw,
                            path_effects=[patheffects.Stroke(linewidth=lw + 1.5, foreground="white"), patheffects.Normal()])
            # Zoomed on the axes (the object covers a few hundred of the frame's pixels), a square at least ZOOM_PX wide.
            seen = np.concatenate(drawn or [np.array([[0.0, 0.0], [w - 1.0, h - 1.0]])])  # the whole frame when neither is ahead
            lo, hi = seen.min(0), seen.max(0)
            centre, half = (lo + hi) / 2, max(ZOOM_PX / 2, (hi - lo).max() / 2 + 15)
            ax.set_xlim(centre[0] - half, centre[0] + half)
            ax.set_ylim(centre[1] + half, centre[1] - half)
            ax.set_axis_off()
            ax.set_title(f"demonstration {k}, frame {t}", fontsize=8)
    fig.suptitle(f"{d.meta['task']}: estimated object axes (solid) and true ones (dashed), {AXIS_LENGTH * 100:.0f} cm", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, 90)


def _plot_paths(path: Path, est: list, true: list, task: str) -> None:
    """Seed 002 Fig. 4, left: the object origin's path in the world, estimated against true, per demonstration."""
    plt = pyplot()

    fig = plt.figure(figsize=(4 * len(est), 4))
    for k, (e, t) in enumerate(zip(est, true)):
        ax = fig.add_subplot(1, len(est), k + 1, projection="3d")
        ax.plot(*t[:, :3, 3].T, "k-", lw=1, label="true")
        ax.plot(*e[:, :3, 3].T, "C1-", lw=1, label="estimated")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.set_title(f"{task}, demonstration {k}")
        ax.set_aspect("equal")  # metres alike on every axis: a flip looks like one
        ax.locator_params(nbins=4)
        ax.tick_params(labelsize=7)
    fig.axes[0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, 90)
