"""Seed 002 Fig. 5 (right): the demonstrations at their own speeds, then aligned, with the nominal ± 2σ."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .learn import LearnedTrajectory

CHANNELS = ("v_x", "v_y", "v_z", "ω_x", "ω_y", "ω_z")


def plot_learned(demos: Sequence[np.ndarray], result: LearnedTrajectory, path: str | Path, title: str = "") -> Path:
    """Writes a PNG with one row per twist coordinate: left, each demonstration against its own
    sample index; right, each at its hidden indices ``τ^k_j`` with the nominal and its ± 2σ band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(6, 2, figsize=(12, 11), sharex="col", constrained_layout=True)
    t = np.arange(len(result.nominal))
    sigma = np.sqrt(result.variance)
    for i in range(6):
        raw, aligned = axes[i]
        for k, (y, tau) in enumerate(zip(demos, result.alignment)):
            raw.plot(np.asarray(y)[:, i], f"C{k % 10}-", lw=1, label=f"demonstration {k}")
            aligned.plot(tau, np.asarray(y)[:, i], f"C{k % 10}-", lw=0.8, alpha=0.6)
        aligned.fill_between(t, result.nominal[:, i] - 2 * sigma[:, i], result.nominal[:, i] + 2 * sigma[:, i],
                             color="k", alpha=0.2, lw=0, label="nominal ± 2σ")
        aligned.plot(t, result.nominal[:, i], "k-", lw=1.2, label="nominal")
        raw.set_ylabel(f"ξ {CHANNELS[i]}")
        for ax in (raw, aligned):
            ax.grid(alpha=0.3)
    axes[0, 0].set_title("demonstrations at their own speeds")
    axes[0, 1].set_title(f"aligned ({result.dynamics} dynamics), nominal ± 2σ")
    axes[-1, 0].set_xlabel("sample")
    axes[-1, 1].set_xlabel("hidden index t")
    axes[0, 0].legend(fontsize=7)
    axes[0, 1].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return Path(path)
