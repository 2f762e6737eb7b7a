"""Early-fusion CNNs that regress the 6-DoF camera twist (seed 000 §2.2, seed 001 §3).

``build(arch, in_channels)`` returns a :class:`FusionNet`: a backbone whose first layer takes the
fused input ``[I1, I2, A1…, A2…]`` (``6 + 2P`` channels; 6 = no fusion) and whose last layer is 6
linear outputs, wrapped with input resizing and normalization and label de-standardization.

Architectures (``arch``):

- ``"resnet18"`` — seed 000 Fig. 2;
- ``"resnet18-half"`` — the same layout at half width (32–256 channels), from scratch only:
  about 3.6× the training throughput of ResNet-18 on 2 cores;
- ``"resnet18-quarter"`` — the same layout at quarter width (16–128 channels), from scratch only:
  the trunk of the ``servo`` preset, at 96×96 3.6× the training step of ``resnet18-half`` at 112
  on 2 cores, with the same validation loss on one scene;
- ``"alexnet"`` — seed 001 Fig. 4, fully connected layers kept except the last;
- ``"ribeiro"`` — Ribeiro et al.'s direct-regression CNN, seed 001's from-scratch baseline,
  Glorot-initialized (:mod:`.ribeiro` says where its layer list comes from).

Pretrained weights come only from a local torchvision-format state dict (``pretrained=PATH``);
the first layer is then inflated by seed 000 eq. (1) (:func:`inflate_rgb_filters`). The two-stage
moment model of seed 001 Fig. 5 is ``build(arch, 6, rgb_images=0)`` trained on the 6 moment maps
alone, then :func:`transfer_map_filters` into ``build(arch, 12)``. Adaptive pools are frozen to
the input size (:mod:`.pooling`) so that every network exports to ONNX.
"""

from __future__ import annotations

import importlib
from typing import Any

ARCHS = ("resnet18", "resnet18-half", "resnet18-quarter", "alexnet", "ribeiro")
#: Smallest input side each backbone's pooling chain accepts.
MIN_INPUT_SIZE = {"resnet18": 32, "resnet18-half": 32, "resnet18-quarter": 32, "alexnet": 63, "ribeiro": 32}



#: Where each public name lives; imported on first use, so that the architecture names are
#: known (e.g. to the command line) without loading torch.
_LAZY = {
    "build": "factory", "FusionNet": "fusion", "GREY_WEIGHTS": "inflation", "first_conv": "inflation",
    "inflate_rgb_filters": "inflation", "transfer_map_filters": "inflation", "StaticAdaptiveAvgPool2d": "pooling",
    "freeze_adaptive_pools": "pooling", "load_state_dict": "pretrained",
    "RibeiroNet": "ribeiro", "SPECS": "torchvision_nets", "torchvision_backbone": "torchvision_nets",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["ARCHS", "GREY_WEIGHTS", "MIN_INPUT_SIZE", "SPECS", "FusionNet", "RibeiroNet", "StaticAdaptiveAvgPool2d",
           "build", "first_conv", "freeze_adaptive_pools", "inflate_rgb_filters", "load_state_dict",
           "transfer_map_filters"]
