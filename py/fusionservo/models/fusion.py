"""The deployable network: resize, per-channel input normalization, backbone, label de-standardization.

Everything a caller would otherwise have to repeat lives in the module as buffers, so the
state dict, the ONNX graph and the TorchScript file all carry it:

- ``input_size``: inputs of another side are resized bilinearly to ``input_size × input_size``
  (the cpu preset trains at a smaller side than the dataset's images);
- ``input_mean`` / ``input_std`` ``(C,)``: per-channel statistics of the training inputs
  (seed 001 §3 "with the mean updated on each input channel"); identity until set;
- ``label_mean`` / ``label_std`` ``(6,)``: the backbone regresses standardized twists
  ``(v − mean)/std``; :meth:`forward` returns metres and radians per second.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .inflation import first_conv


def resize_input(x: torch.Tensor, size: int) -> torch.Tensor:
    """``(B, C, H, W)`` inputs resized bilinearly to ``size × size`` (unchanged when they are)."""
    if x.shape[-2] == size and x.shape[-1] == size:
        return x
    return F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False)


class FusionNet(nn.Module):
    """An early-fusion regressor ``(B, C, H, W) float32 in [0, 1] → (B, 6)`` camera twists."""

    def __init__(self, backbone: nn.Module, in_channels: int, input_size: int):
        super().__init__()
        if first_conv(backbone).in_channels != in_channels:
            raise ValueError(f"backbone takes {first_conv(backbone).in_channels} channels, not {in_channels}")
        self.backbone = backbone
        self.in_channels = int(in_channels)
        self.input_size = int(input_size)
        self.register_buffer("input_mean", torch.zeros(in_channels))
        self.register_buffer("input_std", torch.ones(in_channels))
        self.register_buffer("label_mean", torch.zeros(6))
        self.register_buffer("label_std", torch.ones(6))

    @torch.no_grad()
    def set_statistics(self, input_mean=None, input_std=None, label_mean=None, label_std=None) -> None:
        """Sets any of the four normalization buffers from array-likes of the right length."""
        for name, value in (("input_mean", input_mean), ("input_std", input_std),
                            ("label_mean", label_mean), ("label_std", label_std)):
            if value is None:
                continue
            buf = getattr(self, name)
            t = torch.as_tensor(value, dtype=buf.dtype).reshape(-1)
            if t.shape != buf.shape or not torch.isfinite(t).all():
                raise ValueError(f"{name} must be {buf.numel()} finite numbers, got {tuple(t.shape)}")
            if name.endswith("std") and (t <= 0).any():
                raise ValueError(f"{name} must be > 0, got {t.tolist()}")
            buf.copy_(t)

    def standardized(self, x: torch.Tensor) -> torch.Tensor:
        """The backbone's raw output: the twist in label-standardized units."""
        x = resize_input(x, self.input_size)
        x = (x - self.input_mean.view(1, -1, 1, 1)) / self.input_std.view(1, -1, 1, 1)
        return self.backbone(x)

    def forward(self, x: torch.Tensor, standardized: bool = False) -> torch.Tensor:
        """Twists ``(B, 6)`` in m/s and rad/s, or in standardized units when ``standardized``."""
        y = self.standardized(x)
        return y if standardized else y * self.label_std + self.label_mean
