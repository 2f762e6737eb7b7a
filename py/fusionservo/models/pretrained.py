"""Pretrained weights from a local torchvision-format state-dict file; nothing is ever downloaded."""

from __future__ import annotations

import os
from pathlib import Path

import torch


def load_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Reads a ``{name: tensor}`` state dict saved by ``torch.save(model.state_dict(), path)``.

    Loaded with ``torch.load(..., weights_only=True)``: a file holding pickled objects is refused.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pretrained weights not found: {path} (expected a torchvision-format state dict "
                                "saved with torch.save(model.state_dict()); nothing is downloaded)")
    try:
        sd = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for corrupt, truncated or pickled files
        raise ValueError(f"{path} is not a readable weights-only state dict: {type(e).__name__}: {str(e).splitlines()[0]}") from None
    if not isinstance(sd, dict) or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in sd.items()):
        raise ValueError(f"{path} must hold a mapping from parameter names to tensors (a model.state_dict())")
    return sd
