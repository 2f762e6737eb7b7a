"""Figures of closed-loop episodes, like seed 000 Figs. 8–10: the six velocity curves, the pixel
MSE over time for several controllers on one figure, and a montage of desired / initial / final
images with their difference images."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from typing import TYPE_CHECKING

import numpy as np

from .._plots import pyplot, save_figure

if TYPE_CHECKING:  # report draws episodes; servo writes reports with it, so no runtime import
    from .servo import EpisodeResult

CHANNELS = ("vx (m/s)", "vy (m/s)", "vz (m/s)", "ωx (rad/s)", "ωy (rad/s)", "ωz (rad/s)")


def legend_labels(names: Sequence[str]) -> dict[str, str]:
    """Short legend labels: policy paths lose the folders they all share (a lone path keeps its
    last four parts), so ``…/ablation/surf/seed0/export/model.onnx`` reads ``surf/seed0/export/model.onnx``."""
    paths = [Path(n).parts for n in dict.fromkeys(names) if "/" in n]
    common = 0
    if len(paths) > 1:
        while all(len(p) > common + 1 and p[common] == paths[0][common] for p in paths):
            common += 1
    out = {}
    for n in names:
        parts = Path(n).parts
        out[n] = n if "/" not in n else str(Path(*parts[common:])) if len(paths) > 1 else str(Path(*parts[-4:]))
    return out


def plot_twists(results: Sequence[EpisodeResult], path: str | Path, title: str = "") -> Path:
    """Six panels, one per twist channel, one line per episode (seed 000 Figs. 8–9)."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True, constrained_layout=True)
    label = legend_labels([r.controller for r in results])
    for r in results:
        for k, ax in enumerate(axes.ravel()):
            ax.plot(r.time[1:], r.applied_twist[1:, k], label=label[r.controller], lw=1.2)
    for k, ax in enumerate(axes.ravel()):
        ax.set(title=CHANNELS[k], xlabel="time (s)" if k >= 3 else None)
        ax.axhline(0, color="k", lw=0.5)
        ax.grid(alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    fig.legend(uniq.values(), uniq.keys(), loc="outside lower center", ncol=min(len(uniq), 4), fontsize=8)
    fig.suptitle(title or "camera twist commanded by each controller")
    return save_figure(fig, path, 100)


def plot_pixel_mse(results: Sequence[EpisodeResult], path: str | Path, title: str = "") -> Path:
    """Pixel MSE between desired and current images over time (seed 000 Fig. 10, eq. 7), log scale."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5), constrained_layout=True)
    label = legend_labels([r.controller for r in results])
    for r in results:
        ax.semilogy(r.time, np.maximum(r.pixel_mse, 1e-3), label=f"{label[r.controller]} ({r.stop_reason})")
    ax.set(xlabel="time (s)", ylabel="pixel MSE (0–255²)", title=title or "pixel MSE to the desired image")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, path, 100)


def plot_errors(results: Sequence[EpisodeResult], path: str | Path) -> Path:
    """Translation and rotation error to the desired pose over time, log scale."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    label = legend_labels([r.controller for r in results])
    for r in results:
        axes[0].semilogy(r.time, np.maximum(r.translation_error, 1e-9), label=label[r.controller])
        axes[1].semilogy(r.time, np.maximum(r.rotation_error, 1e-9) * 180 / np.pi, label=label[r.controller])
    axes[0].set(xlabel="time (s)", ylabel="translation error (m)")
    axes[1].set(xlabel="time (s)", ylabel="rotation error (°)")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    return save_figure(fig, path, 100)


def montage(results: Sequence[EpisodeResult], path: str | Path) -> Path:
    """Per episode one row: desired, initial, final, |desired − initial|, |desired − final|."""
    plt = pyplot()
    n = len(results)
    fig, axes = plt.subplots(n, 5, figsize=(13, 2.8 * n), squeeze=False, constrained_layout=True)
    label = legend_labels([r.controller for r in results])
    for row, r in zip(axes, results):
        d, i, f = (x.astype(np.int16) for x in (r.desired_image, r.initial_image, r.final_image))
        panels = [(r.desired_image, "desired"), (r.initial_image, "initial"), (r.final_image, f"final ({r.stop_reason})"),
                  (np.abs(d - i).astype(np.uint8), f"|desired − initial|, MSE {r.pixel_mse[0]:.0f}"),
                  (np.abs(d - f).astype(np.uint8), f"|desired − final|, MSE {r.pixel_mse[-1]:.1f}")]
        for ax, (im, t) in zip(row, panels):
            ax.imshow(im)
            ax.set_title(f"{label[r.controller]}: {t}" if t == "desired" else t, fontsize=8)
            ax.axis("off")
    return save_figure(fig, path, 90)
