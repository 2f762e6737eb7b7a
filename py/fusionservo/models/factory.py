"""``build(arch, in_channels)``: the early-fusion network of one architecture (see the package docstring)."""

from __future__ import annotations

import os

from torch import nn

from . import ARCHS, MIN_INPUT_SIZE
from .fusion import FusionNet
from .pooling import freeze_adaptive_pools
from .ribeiro import RibeiroNet
from .torchvision_nets import torchvision_backbone


def build(arch: str, in_channels: int, pretrained: str | os.PathLike | None = None, input_size: int = 227,
          rgb_images: int = 2, dropout: float | None = None) -> FusionNet:
    """The early-fusion network ``arch`` for ``in_channels`` input channels.

    ``pretrained``: local torchvision-format state dict of the RGB model, or ``None`` (from
    scratch). ``input_size``: side the input is resized to (paper: 227). ``rgb_images``: number
    of RGB images at the front of the input (2; 0 for a maps-only network). ``dropout``: override
    of the architecture's dropout probability (AlexNet, Ribeiro: 0.5).
    """
    if arch not in ARCHS:
        raise ValueError(f"unknown arch {arch!r}; expected one of {ARCHS}")
    if int(in_channels) != in_channels or in_channels < 1:
        raise ValueError(f"in_channels must be a positive integer, got {in_channels}")
    if int(input_size) != input_size or input_size < MIN_INPUT_SIZE[arch]:
        raise ValueError(f"input_size for {arch} must be an integer ≥ {MIN_INPUT_SIZE[arch]}, got {input_size}")
    if in_channels < 3 * rgb_images:
        raise ValueError(f"in_channels={in_channels} cannot hold {rgb_images} RGB images (needs ≥ {3 * rgb_images})")
    if arch == "ribeiro":
        if pretrained is not None:
            raise ValueError("ribeiro is trained from scratch with Glorot initialization (seed 001 §4.2.4); "
                             "it takes no pretrained weights")
        backbone: nn.Module = RibeiroNet(in_channels, dropout)
    else:
        backbone = torchvision_backbone(arch, in_channels, pretrained, rgb_images, dropout)
    # Fixed pooling windows for this input size: exact, and exportable to ONNX.
    return FusionNet(freeze_adaptive_pools(backbone, in_channels, input_size), in_channels, input_size)
