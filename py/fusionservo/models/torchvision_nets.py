"""ResNet-18 (seed 000 §2.2, Fig. 2), its half- and quarter-width variants and AlexNet (seed 001 §3, Fig. 4) as early-fusion regressors.

Both start from torchvision's definition with ``weights=None`` (nothing is downloaded). With a
local torchvision-format state dict the RGB network is loaded first, then its first convolution
is widened to the fused input by seed 000 eq. (1) (:func:`~.inflation.inflate_rgb_filters`);
without one every layer keeps torchvision's own random initialization. The last layer becomes
6 linear outputs with no activation after it, so velocities of either sign can come out
(seed 000 §2.2). AlexNet keeps its whole fully connected block except that last layer
(seed 001 §3). torchvision's AlexNet is the one-GPU variant (64 first-layer filters, no LRN), not
the 96-filter Caffe model seed 001 used from MATLAB: the pretrained weights people have locally are
torchvision's.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

import torch
import torchvision
from torch import nn

from .inflation import inflate_rgb_filters, widen_conv
from .pretrained import load_state_dict

N_OUTPUTS = 6


def _resnet_init(conv: nn.Conv2d) -> None:
    # torchvision's ResNet initializes every convolution this way.
    nn.init.kaiming_normal_(conv.weight, mode="fan_out", nonlinearity="relu")


def _default_init(conv: nn.Conv2d) -> None:
    # torchvision's AlexNet keeps PyTorch's default layer initialization.
    conv.reset_parameters()


@dataclass(frozen=True)
class _Spec:
    make: Callable[[float | None], nn.Module]
    first_conv: str  # path of the convolution that sees the input
    last_linear: str  # path of the classifier layer replaced by 6 outputs
    init_conv: Callable[[nn.Conv2d], None]


def _resnet18(dropout: float | None) -> nn.Module:
    if dropout:
        raise ValueError(f"resnet18 has no dropout layer; got dropout={dropout}")
    return torchvision.models.resnet18(weights=None)


class _NarrowResNet18(torchvision.models.ResNet):
    """ResNet-18's layout (BasicBlock × [2, 2, 2, 2], seed 000 Fig. 2) with the four stages
    ``widths`` channels wide instead of 64–512: trunks that train and run on 2 cores."""

    def __init__(self, widths: tuple[int, int, int, int]) -> None:
        nn.Module.__init__(self)  # torchvision's __init__ hard-codes the widths; the layers are its own
        w = widths
        self._norm_layer, self.dilation, self.groups, self.base_width, self.inplanes = nn.BatchNorm2d, 1, 1, 64, w[0]
        self.conv1 = nn.Conv2d(3, w[0], kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1, self.relu, self.maxpool = nn.BatchNorm2d(w[0]), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2, 1)
        block = torchvision.models.resnet.BasicBlock
        self.layer1 = self._make_layer(block, w[0], 2)
        self.layer2, self.layer3, self.layer4 = (self._make_layer(block, c, 2, stride=2) for c in w[1:])
        self.avgpool, self.fc = nn.AdaptiveAvgPool2d((1, 1)), nn.Linear(w[3], 1000)
        for m in self.modules():  # torchvision's ResNet initialization
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.constant_(m.weight, 1)
                nn.init.constant_(m.bias, 0)


#: Stage widths of the narrow ResNet-18 trunks (ResNet-18 itself: 64, 128, 256, 512).
NARROW_WIDTHS = {"resnet18-half": (32, 64, 128, 256), "resnet18-quarter": (16, 32, 64, 128)}


def _narrow_resnet18(name: str) -> Callable[[float | None], nn.Module]:
    def make(dropout: float | None) -> nn.Module:
        if dropout:
            raise ValueError(f"{name} has no dropout layer; got dropout={dropout}")
        return _NarrowResNet18(NARROW_WIDTHS[name])
    return make


def _alexnet(dropout: float | None) -> nn.Module:
    return torchvision.models.alexnet(weights=None, dropout=0.5 if dropout is None else float(dropout))


SPECS = {
    "resnet18": _Spec(_resnet18, "conv1", "fc", _resnet_init),
    "alexnet": _Spec(_alexnet, "features.0", "classifier.6", _default_init),
    **{name: _Spec(_narrow_resnet18(name), "conv1", "fc", _resnet_init) for name in NARROW_WIDTHS},
}


def torchvision_backbone(name: str, in_channels: int, pretrained: str | os.PathLike | None = None,
                         rgb_images: int = 2, dropout: float | None = None) -> nn.Module:
    """torchvision's ``name`` with a first layer for ``in_channels`` inputs and 6 linear outputs.

    ``pretrained``: path of a torchvision-format state dict of the RGB model (1000 classes), or
    ``None`` to train from scratch. ``rgb_images``: how many RGB images lead the input (2 for
    I1, I2; 0 for the maps-only first stage of seed 001 Fig. 5).
    """
    spec = SPECS[name]
    net = spec.make(dropout)
    if pretrained is not None and name in NARROW_WIDTHS:
        raise ValueError(f"{name} has no torchvision weights; it is trained from scratch")
    if pretrained is not None:
        state = load_state_dict(pretrained)
        try:
            net.load_state_dict(state, strict=True)
        except RuntimeError as e:
            detail = " ".join(str(e).split())[:400]
            raise ValueError(f"{pretrained} is not a torchvision {name} state dict: {detail}") from None
    old = net.get_submodule(spec.first_conv)
    new = widen_conv(old, in_channels)
    with torch.no_grad():
        if pretrained is not None:
            new.weight.copy_(inflate_rgb_filters(old.weight, in_channels, rgb_images))
            if old.bias is not None:
                new.bias.copy_(old.bias)
        else:
            spec.init_conv(new)
    net.set_submodule(spec.first_conv, new)
    last = net.get_submodule(spec.last_linear)
    net.set_submodule(spec.last_linear, nn.Linear(last.in_features, N_OUTPUTS))
    return net
