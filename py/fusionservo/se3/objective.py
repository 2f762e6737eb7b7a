"""The training objective of seed 002 (Fig. 2): both frames of a consecutive pair through the same
network, the forward and backward photometric and depth-consistency losses of the predicted poses
on the completed depth (eqs. 2–6), the volume loss on each frame's mask (eqs. 7–9), and the
autoencoder's RGB and depth reconstruction (eqs. 12–13), weighted."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .losses import autoencoder_loss, bench_loss, depth_loss, volume_box, volume_loss
from .network import PoseOutput, PoseUNet
from .warp import pair_losses


WARP_DEPTHS = ("completed", "sensor")


@dataclass(frozen=True)
class LossWeights:
    """Weights of the terms and the volume box's margin (metres); ``target_rotation`` and
    ``target_translation``: the pose regression's weights of the rotation and the translation
    (:func:`pose_regression`)."""

    photo: float = 1.0
    consis: float = 10.0
    volume: float = 100.0
    auto: float = 1.0
    depth: float = 10.0
    margin: float = 0.02
    target_rotation: float = 1.0
    target_translation: float = 30.0


def pose_regression(g: torch.Tensor, target: torch.Tensor, rotation_weight: float, translation_weight: float) -> torch.Tensor:
    """``u·‖t̂ − t‖² + w·‖R̂ − R‖²_F`` per pose ``(..., 4, 4)`` (metres², ``u = translation_weight``,
    ``w = rotation_weight``; a rotation error θ costs ``w·8·sin²(θ/2) ≈ 2w·θ²``), averaged: the
    supervised control's loss and the motion start's (against the accumulated pair motions)."""
    return (translation_weight * ((g[..., :3, 3] - target[..., :3, 3]) ** 2).sum(-1)
            + rotation_weight * ((g[..., :3, :3] - target[..., :3, :3]) ** 2).sum((-1, -2))).mean()


@dataclass(frozen=True)
class KnownPoses:
    """The semi-supervised mode's frames of known world pose (seed 002 §IV.B, eq. 11): the
    network's ``inputs`` ``(E, C, H, W)``, their cameras ``g_wc`` ``(E, 4, 4)``, the world twists
    ``xi_w`` ``(E, 6)`` and the term's weight."""

    inputs: torch.Tensor
    g_wc: torch.Tensor
    xi_w: torch.Tensor
    weight: float


def siamese_loss(model: PoseUNet, rgb: torch.Tensor, depth: torch.Tensor, mask: torch.Tensor, K: torch.Tensor,
                 weights: LossWeights = LossWeights(), warp_depth: str = "completed",
                 targets: torch.Tensor | None = None, known: KnownPoses | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """The weighted loss of a batch of pairs and its terms: ``rgb`` ``(B, 2, H, W, 3)`` uint8,
    ``depth`` ``(B, 2, H, W)`` metres (NaN lost), ``mask`` ``(B, 2, H, W)`` bool (the object),
    frame 0 at t and frame 1 at t+1. ``warp_depth="completed"`` back-projects the network's
    completed depth in eqs. 2–6 (the seed's); ``"sensor"`` the measured one, its missing pixels
    left out of eqs. 5–6. ``targets`` ``(B, 2, 4, 4)``: poses to regress both frames' onto
    (:func:`pose_regression`, the term ``target``) beside the weighted terms; terms of weight 0
    are not computed. ``known``: the benchmark loss (eq. 11) on those frames, the term ``bench``;
    they go through the network in one batch with the pairs' first frames, so that BatchNorm
    normalizes them with the pairs' statistics, not with those of the few static end frames alone."""
    if warp_depth not in WARP_DEPTHS:
        raise ValueError(f"warp_depth must be one of {WARP_DEPTHS}, got {warp_depth!r}")
    if rgb.ndim != 5 or rgb.shape[1] != 2 or depth.shape != rgb.shape[:4] or mask.shape != rgb.shape[:4]:
        raise ValueError(f"a batch of pairs is rgb (B, 2, H, W, 3), depth and mask (B, 2, H, W); got {tuple(rgb.shape)}, "
                         f"{tuple(depth.shape)}, {tuple(mask.shape)}")
    first = model.input_of(rgb[:, 0], depth[:, 0], mask[:, 0])
    b = len(first)
    both = model(first if known is None else torch.cat([first, known.inputs]))
    outs = [PoseOutput(both.xi[:b], both.g[:b], both.rgb[:b], both.depth[:b]),
            model(model.input_of(rgb[:, 1], depth[:, 1], mask[:, 1]))]
    images = tuple(rgb[:, i].permute(0, 3, 1, 2).float() / 255 for i in (0, 1))
    poses = tuple(o.g for o in outs)
    K = K.to(torch.float32)
    warped = tuple(o.depth for o in outs) if warp_depth == "completed" else (depth[:, 0].float(), depth[:, 1].float())
    zero = torch.zeros((), dtype=torch.float32)
    photo, consis = (pair_losses(images, warped, (mask[:, 0], mask[:, 1]), poses, K) if weights.photo or weights.consis
                     else (zero, zero))
    vol = (sum(volume_loss(g[:, :3, 3], *volume_box(depth[:, i].float(), mask[:, i], K, weights.margin))
               for i, g in enumerate(poses)) if weights.volume else zero)
    auto = sum(autoencoder_loss(images[i], outs[i].rgb) for i in (0, 1))
    dep = sum(depth_loss(depth[:, i].float(), outs[i].depth) for i in (0, 1))
    total = (weights.photo * photo + weights.consis * consis + weights.volume * vol + weights.auto * auto
             + weights.depth * dep)
    parts = {"photo": photo, "consis": consis, "volume": vol, "auto": auto, "depth": dep}
    if targets is not None:
        parts["target"] = pose_regression(torch.stack(poses, 1), targets, weights.target_rotation, weights.target_translation)
        total = total + parts["target"]
    if known is not None:
        parts["bench"] = bench_loss(known.g_wc, both.g[b:], known.xi_w)
        total = total + known.weight * parts["bench"]
    parts["total"] = total
    return total, {k: float(v.detach()) for k, v in parts.items()}
