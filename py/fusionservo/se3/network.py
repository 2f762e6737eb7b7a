"""Seed 002 §V's network: a U-Net autoencoder on one RGB-D frame whose bottleneck's fully
connected layers predict the object's twist coordinates ``ξ^c``; the decoder reconstructs the
RGB image and a completed depth (eqs. 12–13), which replaces the sensor's depth in eq. 2.
Two frames go through the same weights (the Siamese pair of Fig. 2)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from .lie import twist_of

HEADS = ("twist", "pose")


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True),
                         nn.Conv2d(c_out, c_out, 3, padding=1), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class GridPool(nn.Module):
    """Average pooling to a fixed ``(rows, cols)`` grid with ``nn.AdaptiveAvgPool2d``'s bins
    (``[⌊i·n/k⌋, ⌈(i+1)·n/k⌉)``), computed as two averaging matrices: ONNX exports it at any
    input size, which it does not for the adaptive pool when the grid does not divide the input."""

    def __init__(self, size: tuple[int, int]):
        super().__init__()
        self.size = tuple(size)

    @staticmethod
    def _bins(n: int, k: int, like: torch.Tensor) -> torch.Tensor:
        i = torch.arange(k)[:, None]
        j = torch.arange(n)[None]
        inside = (j >= (i * n) // k) & (j < -((-(i + 1) * n) // k))
        return (inside / inside.sum(1, keepdim=True)).to(like.dtype)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = int(x.shape[-2]), int(x.shape[-1])
        return self._bins(h, self.size[0], x) @ x @ self._bins(w, self.size[1], x).T


@dataclass
class PoseOutput:
    """``xi`` ``(B, 6)`` twists ``(v, ω)`` of ``cTo``; ``rgb`` ``(B, 3, H, W)`` in [0, 1]; ``depth``
    ``(B, H, W)`` metres, > 0 everywhere (the completed depth)."""

    xi: torch.Tensor
    rgb: torch.Tensor
    depth: torch.Tensor


class PoseUNet(nn.Module):
    """``levels`` poolings of ``width·2^k`` channels; input ``(B, 4, H, W)`` = RGB in [0, 1] and the
    sensor depth in metres with missing pixels as 0, ``H`` and ``W`` divisible by ``2^levels``; the
    bottleneck, average-pooled to ``pool``, feeds two fully connected layers (``hidden`` units).
    ``depth_scale`` (metres) sets the completed depth's typical value at initialization, and
    ``xi_init`` the twist the head predicts before training (the table-top object a metre away).
    ``head="twist"`` has the last layer output ``ξ^c`` itself (the seed's); ``head="pose"`` has it
    output the translation ``t`` and rotation vector ``ω`` of ``cTo`` and maps them to ``ξ^c``
    (:func:`~.lie.twist_of`): the same features, but a change of ``ω`` turns the object about its
    own origin instead of also swinging it about the camera by ``∂(V(ω)v)/∂ω`` (≈ ‖v‖/2 per
    radian, half a metre at the table)."""

    def __init__(self, size: tuple[int, int], width: int = 16, levels: int = 4, hidden: int = 256,
                 depth_scale: float = 1.0, xi_init=(0.0, 0.0, 1.0, 0.0, 0.0, 0.0), pool: tuple[int, int] = (3, 6),
                 head: str = "twist"):
        super().__init__()
        h, w = size
        if h % 2**levels or w % 2**levels:
            raise ValueError(f"image size {h}×{w} must be divisible by 2^levels = {2**levels}")
        if head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, got {head!r}")
        self.head_kind = head
        chans = [width * 2**k for k in range(levels + 1)]
        self.down = nn.ModuleList([_block(4, chans[0])] + [_block(chans[k], chans[k + 1]) for k in range(levels)])
        self.up = nn.ModuleList([nn.ConvTranspose2d(chans[k + 1], chans[k], 2, stride=2) for k in reversed(range(levels))])
        self.merge = nn.ModuleList([_block(2 * chans[k], chans[k]) for k in reversed(range(levels))])
        self.out = nn.Conv2d(chans[0], 4, 1)
        # Pooled to a fixed grid first, so the fully connected layers' size does not grow with the image.
        self.head = nn.Sequential(GridPool(pool), nn.Flatten(), nn.Linear(chans[-1] * pool[0] * pool[1], hidden),
                                  nn.ReLU(inplace=True), nn.Linear(hidden, 6))
        nn.init.zeros_(self.head[-1].weight)
        with torch.no_grad():  # ω = 0 at the start: both heads' outputs are then the same numbers
            self.head[-1].bias.copy_(torch.as_tensor(xi_init, dtype=torch.float32))
        self.depth_scale = float(depth_scale)

    def _encode(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        if x.ndim != 4 or x.shape[1] != 4:
            raise ValueError(f"input must be (B, 4, H, W) RGB-D, got shape {tuple(x.shape)}")
        skips = []
        for k, block in enumerate(self.down):
            x = block(x if k == 0 else nn.functional.max_pool2d(x, 2))
            skips.append(x)
        xi = self.head(x)
        if self.head_kind == "pose":
            xi = twist_of(xi[:, :3], xi[:, 3:])
        return xi, skips

    def pose(self, x: torch.Tensor) -> torch.Tensor:
        """Only ``ξ^c`` ``(B, 6)``: the encoder and the head, without the decoder (the estimator in the loop)."""
        return self._encode(x)[0]

    def forward(self, x: torch.Tensor) -> PoseOutput:
        xi, skips = self._encode(x)
        x = skips[-1]
        for up, merge, skip in zip(self.up, self.merge, reversed(skips[:-1])):
            x = merge(torch.cat([up(x), skip], 1))
        y = self.out(x)
        return PoseOutput(xi, torch.sigmoid(y[:, :3]), self.depth_scale * nn.functional.softplus(y[:, 3]) + 1e-3)


def network_input(rgb: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """``(B, 4, H, W)`` from ``rgb`` ``(B, H, W, 3)`` uint8 and ``depth`` ``(B, H, W)`` metres (NaN lost)."""
    if rgb.ndim != 4 or rgb.shape[-1] != 3 or depth.shape != rgb.shape[:3]:
        raise ValueError(f"rgb must be (B, H, W, 3) and depth (B, H, W), got {tuple(rgb.shape)} and {tuple(depth.shape)}")
    return torch.cat([rgb.permute(0, 3, 1, 2).float() / 255, torch.nan_to_num(depth.float(), nan=0.0)[:, None]], 1)
