"""Matplotlib without a display: the pyplot every figure of the package is drawn with, and how a
finished figure is written."""

from __future__ import annotations

from pathlib import Path


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (headless machines, no window), imported on first use."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path, dpi: int) -> Path:
    """Writes ``fig`` to ``path`` and frees it."""
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)
    return Path(path)
