"""The run folder of one training: reading its config, loading its weights, writing its files.

``config.json`` (full config, derived facts, seeds), ``checkpoint.pt``, ``best.pt``, ``metrics.csv``
and ``summary.json`` — see :mod:`fusionservo.learn.train` for what each holds.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch

from .._io import atomic_file, read_json, write_text_atomic
from ..models import FusionNet, build
from .config import FORMAT_VERSION


class RunError(ValueError):
    """A run folder, checkpoint or configuration that cannot be used as asked."""


def save_atomic(obj: dict, path: Path) -> None:
    """``torch.save`` through :func:`~fusionservo._io.atomic_file`: a reader never sees half a file."""
    with atomic_file(path) as f:
        torch.save(obj, f)


def load_pt(path: Path, kind: str) -> dict:
    """A weights-only ``.pt`` file written by this module, with a clear error if corrupt or foreign."""
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, bad pickle, foreign object: all unusable
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise RunError(f"{path} is corrupt or truncated ({type(e).__name__}: {first[:200]}); "
                       "delete it to start again or restore it from a copy") from None
    if not isinstance(obj, dict) or obj.get("kind") != kind or obj.get("format_version") != FORMAT_VERSION:
        raise RunError(f"{path} is not a fusionservo {kind} file of format_version {FORMAT_VERSION}")
    return obj


def model_from_derived(cfg: Mapping, derived: Mapping, pretrained: str | None = None) -> FusionNet:
    """The network a run trains (weights random or from ``pretrained``; buffers at identity)."""
    return build(cfg["arch"], derived["in_channels"], pretrained, cfg["input_size"], derived["rgb_images"], cfg["dropout"])


def read_run(run: str | os.PathLike) -> dict:
    """The parsed ``config.json`` of a run folder, with clear errors for a missing or foreign folder."""
    run = Path(run)
    if not run.is_dir():
        raise FileNotFoundError(f"run folder not found: {run}")
    path = run / "config.json"
    meta = read_json(path, f"{run} is not a training run: config.json not found", RunError)
    if meta.get("kind") != "fusionservo-run" or meta.get("format_version") != FORMAT_VERSION:
        raise RunError(f"{path} is not a fusionservo run of format_version {FORMAT_VERSION}")
    return meta


def load_run(run: str | os.PathLike, which: str = "best") -> tuple[dict, FusionNet]:
    """``(config.json contents, network in eval mode)`` of a run; ``which``: ``best`` or ``last``."""
    meta = read_run(run)
    path = Path(run) / ("best.pt" if which == "best" else "checkpoint.pt")
    if not path.is_file():
        raise FileNotFoundError(f"{run} has no {path.name} yet: train it for at least one epoch")
    state = load_pt(path, "model" if which == "best" else "checkpoint")
    model = model_from_derived(meta["config"], meta["derived"])
    try:
        model.load_state_dict(state["model"], strict=True)
    except RuntimeError as e:
        raise RunError(f"{path} does not fit the network in {run}/config.json: {' '.join(str(e).split())[:300]}") from None
    return meta, model.eval()


def write_metrics(run: Path, history: Sequence[Mapping]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["epoch", "train_loss", "val_loss", "lr", "time"])
    for h in history:
        w.writerow([h["epoch"], f"{h['train_loss']:.8g}", f"{h['val_loss']:.8g}", f"{h['lr']:.8g}", f"{h['time']:.3f}"])
    write_text_atomic(run / "metrics.csv", buf.getvalue())
