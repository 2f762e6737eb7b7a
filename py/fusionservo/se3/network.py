"""Seed 002 §V's network: a U-Net autoencoder on one RGB-D frame whose bottleneck's fully
connected layers predict the object's twist coordinates ``ξ^c``; the decoder reconstructs the
RGB image and a completed depth (eqs. 12–13), which replaces the sensor's depth in eq. 2.
Two frames go through the same weights (the Siamese pair of Fig. 2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .lie import rotation_6d, se3_exp, se3_log, twist_of

HEADS = ("twist", "pose", "anchored")
#: ``rgbd``: the seed's 4 channels; ``rgbdm``: + the object's mask (1 on it, 0 elsewhere), which the seed assumes given.
INPUTS = ("rgbd", "rgbdm")
#: How the ``pose`` and ``anchored`` heads output the rotation: a rotation vector ``ω`` or Zhou et al.'s 6-D representation.
ROTATIONS = ("vector", "6d")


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
    """``xi`` ``(B, 6)`` twists ``(v, ω)`` of ``cTo`` and ``g`` ``(B, 4, 4)`` the same poses (the
    losses take ``g``: with the 6-D rotation, ``xi`` is its logarithm, discontinuous at π);
    ``rgb`` ``(B, 3, H, W)`` in [0, 1]; ``depth`` ``(B, H, W)`` metres, > 0 everywhere (the
    completed depth)."""

    xi: torch.Tensor
    g: torch.Tensor
    rgb: torch.Tensor
    depth: torch.Tensor


class PoseUNet(nn.Module):
    """``levels`` poolings of ``width·2^k`` channels; input ``(B, 4, H, W)`` = RGB in [0, 1] and the
    sensor depth in metres with missing pixels as 0 (``(B, 5, H, W)``, + the mask, with
    ``inputs="rgbdm"``), ``H`` and ``W`` divisible by ``2^levels``; the
    bottleneck, average-pooled to ``pool``, feeds two fully connected layers (``hidden`` units).
    ``depth_scale`` (metres) sets the completed depth's typical value at initialization, and
    ``xi_init`` the twist the head predicts before training (the table-top object a metre away).
    ``head="twist"`` has the last layer output ``ξ^c`` itself (the seed's); ``head="pose"`` has it
    output the translation ``t`` and rotation vector ``ω`` of ``cTo`` and maps them to ``ξ^c``
    (:func:`~.lie.twist_of`): the same features, but a change of ``ω`` turns the object about its
    own origin instead of also swinging it about the camera by ``∂(V(ω)v)/∂ω`` (≈ ‖v‖/2 per
    radian, half a metre at the table). ``head="anchored"`` (needs ``inputs="rgbdm"`` and the
    input size's intrinsics ``K``) outputs ``ω`` and an offset ``Δt`` from the centroid of the
    mask's back-projected sensor depth: ``t = c + Δt``, so the network no longer regresses where
    the object is in the image and how far, which the mask and depth already say, only where its
    origin sits against its visible surface. ``inputs="rgbdm"`` adds the mask as a fifth channel.
    ``rotation="6d"`` (``pose`` and ``anchored`` heads) outputs the rotation as two vectors
    orthonormalized (:func:`~.lie.rotation_6d`) instead of ``ω``: no 3-D rotation output can
    follow a full turn continuously, and the flipping box turns through 2π twice.
    ``crop > 0`` (needs ``inputs="rgbdm"``) adds an object view: a ``crop×crop`` window of the
    input centred on the mask (:meth:`object_crop`), through its own three-level encoder, whose
    features join the bottleneck's before the fully connected layers. At the ``cpu`` preset's
    64×144 the box covers ≈ 300 pixels, about one cell of the bottleneck's grid: the head then
    had to read the rotation from wherever that cell lies; the window shows it centred and at
    one scale."""

    def __init__(self, size: tuple[int, int], width: int = 16, levels: int = 4, hidden: int = 256,
                 depth_scale: float = 1.0, xi_init=(0.0, 0.0, 1.0, 0.0, 0.0, 0.0), pool: tuple[int, int] = (3, 6),
                 head: str = "twist", inputs: str = "rgbd", K=None, rotation: str = "vector", crop: int = 0):
        super().__init__()
        h, w = size
        if h % 2**levels or w % 2**levels:
            raise ValueError(f"image size {h}×{w} must be divisible by 2^levels = {2**levels}")
        if head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, got {head!r}")
        if inputs not in INPUTS:
            raise ValueError(f"inputs must be one of {INPUTS}, got {inputs!r}")
        if rotation not in ROTATIONS or (rotation == "6d" and head == "twist"):
            raise ValueError(f"rotation must be one of {ROTATIONS} ('6d' with the pose or anchored head), got {rotation!r} "
                             f"with head {head!r}")
        if head == "anchored" and (inputs != "rgbdm" or K is None):
            raise ValueError("head='anchored' needs the mask in the input (inputs='rgbdm') and the intrinsics K at the input size")
        if isinstance(crop, bool) or not isinstance(crop, int) or crop < 0 or crop % 8 or (crop and inputs != "rgbdm"):
            raise ValueError(f"crop must be 0 (none) or a multiple of 8 pixels with inputs='rgbdm' (it is centred on the mask), "
                             f"got {crop!r} with inputs {inputs!r}")
        self.head_kind, self.inputs, self.rotation, self.crop = head, inputs, rotation, crop
        self.channels = 4 + (inputs == "rgbdm")
        if head == "anchored":
            # Each pixel's ray K⁻¹·(u, v, 1): a buffer, so a loaded network keeps the K it was trained with.
            u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
            rays = np.linalg.solve(np.asarray(K, dtype=np.float64), np.stack([u.ravel(), v.ravel(), np.ones(h * w)]))
            self.register_buffer("rays", torch.tensor(rays.reshape(3, h, w), dtype=torch.float32))
            xi_init = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # Δt = 0: the origin at the centroid to start with
        chans = [width * 2**k for k in range(levels + 1)]
        self.down = nn.ModuleList([_block(self.channels, chans[0])] + [_block(chans[k], chans[k + 1]) for k in range(levels)])
        self.up = nn.ModuleList([nn.ConvTranspose2d(chans[k + 1], chans[k], 2, stride=2) for k in reversed(range(levels))])
        self.merge = nn.ModuleList([_block(2 * chans[k], chans[k]) for k in reversed(range(levels))])
        self.out = nn.Conv2d(chans[0], 4, 1)
        if crop:
            # Three levels to a (crop/8)² grid of 4·width channels; + the window's centre and depth (3 numbers).
            self.crop_net = nn.ModuleList([_block(5, width), _block(width, 2 * width), _block(2 * width, 4 * width)])
        view = (4 * width * (crop // 8) ** 2 + 3) if crop else 0
        # Pooled to a fixed grid first, so the fully connected layers' size does not grow with the image.
        self.head = nn.Sequential(GridPool(pool), nn.Flatten(), nn.Linear(chans[-1] * pool[0] * pool[1] + view, hidden),
                                  nn.ReLU(inplace=True), nn.Linear(hidden, 9 if rotation == "6d" else 6))
        nn.init.zeros_(self.head[-1].weight)
        # ω = 0 (or the identity's two columns) at the start: every head's outputs are then the same numbers.
        start = list(xi_init[:3]) + ([1.0, 0.0, 0.0, 0.0, 1.0, 0.0] if rotation == "6d" else list(xi_init[3:]))
        with torch.no_grad():
            self.head[-1].bias.copy_(torch.as_tensor(start, dtype=torch.float32))
        self.depth_scale = float(depth_scale)

    def input_of(self, rgb: torch.Tensor, depth: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """This network's input (:func:`network_input`, the mask as a channel only for ``inputs="rgbdm"``)."""
        return network_input(rgb, depth, mask if self.inputs == "rgbdm" else None)

    def centroid(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, 3)`` the mean camera-frame point of the masked pixels with depth (0 where there is none)."""
        on = x[:, 4] * (x[:, 3] > 0)
        return torch.einsum("bhw,chw->bc", on * x[:, 3], self.rays) / on.sum((1, 2)).clamp(min=1.0)[:, None]

    def object_crop(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, 5, crop, crop)`` the window of ``x`` about the mask's pixel centroid, ``2·√(mask pixels)``
        wide (bilinear; the box's extent at any distance), its depth relative to the mask's mean depth
        (0 where unknown), and ``(B, 3)`` the window's centre in normalized image coordinates and that mean depth."""
        h, w = x.shape[-2:]
        m = x[:, 4]
        valid = (x[:, 3] > 0).to(x.dtype)
        n = m.sum((1, 2)).clamp(min=1.0)
        u = torch.arange(w, dtype=x.dtype)
        v = torch.arange(h, dtype=x.dtype)
        cu, cv = (m.sum(1) * u).sum(1) / n, (m.sum(2) * v).sum(1) / n
        cz = (m * valid * x[:, 3]).sum((1, 2)) / (m * valid).sum((1, 2)).clamp(min=1.0)
        half = n.sqrt().clamp(min=2.0)
        base = (2 * torch.arange(self.crop, dtype=x.dtype) + 1) / self.crop - 1  # the window's pixel centres in [-1, 1]
        # grid_sample's normalized coordinates (align_corners=False): pixel p ↦ (2p + 1)/size − 1.
        gx = ((2 * (cu[:, None] + half[:, None] * base) + 1) / w - 1)[:, None, :].expand(-1, self.crop, -1)
        gy = ((2 * (cv[:, None] + half[:, None] * base) + 1) / h - 1)[:, :, None].expand(-1, -1, self.crop)
        rel = (x[:, 3] - cz[:, None, None]) * valid
        image = torch.cat([x[:, :3], rel[:, None], m[:, None]], 1)
        window = nn.functional.grid_sample(image, torch.stack([gx, gy], -1), mode="bilinear", padding_mode="zeros",
                                           align_corners=False)
        return window, torch.stack([(2 * cu + 1) / w - 1, (2 * cv + 1) / h - 1, cz], 1)

    def _view(self, x: torch.Tensor) -> torch.Tensor:
        window, where = self.object_crop(x)
        y = window
        for k, block in enumerate(self.crop_net):
            y = block(y if k == 0 else nn.functional.max_pool2d(y, 2))
        return torch.cat([nn.functional.max_pool2d(y, 2).flatten(1), where], 1)

    def _encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, list[torch.Tensor]]:
        if x.ndim != 4 or x.shape[1] != self.channels:
            raise ValueError(f"input must be (B, {self.channels}, H, W) ({self.inputs}), got shape {tuple(x.shape)}")
        skips = []
        y = x
        for k, block in enumerate(self.down):
            y = block(y if k == 0 else nn.functional.max_pool2d(y, 2))
            skips.append(y)
        features = self.head[:2](y)
        out = self.head[2:](torch.cat([features, self._view(x)], 1) if self.crop else features)
        if self.head_kind == "twist":
            return out, se3_exp(out), skips
        t = out[:, :3] + (self.centroid(x) if self.head_kind == "anchored" else 0)
        if self.rotation == "vector":
            xi = twist_of(t, out[:, 3:])
            return xi, se3_exp(xi), skips
        bottom = torch.cat([torch.zeros_like(t), torch.ones_like(t[:, :1])], 1)[:, None]  # from t: the batch stays dynamic in ONNX
        g = torch.cat([torch.cat([rotation_6d(out[:, 3:]), t[:, :, None]], -1), bottom], -2)
        return se3_log(g), g, skips

    def pose(self, x: torch.Tensor) -> torch.Tensor:
        """Only ``ξ^c`` ``(B, 6)``: the encoder and the head, without the decoder (the estimator in the loop)."""
        return self._encode(x)[0]

    def forward(self, x: torch.Tensor) -> PoseOutput:
        xi, g, skips = self._encode(x)
        x = skips[-1]
        for up, merge, skip in zip(self.up, self.merge, reversed(skips[:-1])):
            x = merge(torch.cat([up(x), skip], 1))
        y = self.out(x)
        return PoseOutput(xi, g, torch.sigmoid(y[:, :3]), self.depth_scale * nn.functional.softplus(y[:, 3]) + 1e-3)


def network_input(rgb: torch.Tensor, depth: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """``(B, 4, H, W)`` from ``rgb`` ``(B, H, W, 3)`` uint8 and ``depth`` ``(B, H, W)`` metres (NaN
    lost); ``(B, 5, H, W)`` with ``mask`` ``(B, H, W)`` bool (the object) as the fifth channel."""
    if rgb.ndim != 4 or rgb.shape[-1] != 3 or depth.shape != rgb.shape[:3] or (mask is not None and mask.shape != depth.shape):
        raise ValueError(f"rgb must be (B, H, W, 3), depth and mask (B, H, W), got {tuple(rgb.shape)}, {tuple(depth.shape)}"
                         + ("" if mask is None else f", {tuple(mask.shape)}"))
    parts = [rgb.permute(0, 3, 1, 2).float() / 255, torch.nan_to_num(depth.float(), nan=0.0)[:, None]]
    return torch.cat(parts + ([] if mask is None else [mask.float()[:, None]]), 1)
