"""Export of a trained pose network for the loop, without torch: ``fusionservo se3 export --run RUN``
→ ``RUN/export/pose.onnx`` and its sidecar ``pose.onnx.json``.

The graph is the estimator only (:meth:`~.network.PoseUNet.pose`: encoder and head, no decoder):
``input`` ``(batch, C, H, W)`` float32 at the run's input size — RGB in [0, 1], the sensor
depth in metres with missing pixels as 0 and, for a run with ``inputs="rgbdm"`` (C = 5), the
object's mask as 0/1 (:func:`~.network.network_input`) — → ``xi`` ``(batch, 6)``, the twist
``(v, ω)`` of ``cTo``. A frame of another size is resized first as training did (RGB
area-averaged, depth and mask nearest; :func:`estimator_input`) and its ``K`` scaled the same
way. Before the file is moved into place onnxruntime runs it on the run's first frames and
must match torch within ``learn.export.PARITY_ATOL`` (:func:`fusionservo.learn.export.export_module`).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from .._io import sha256_file, write_json_atomic
from ..data.demos import load_demos
from .train import load_se3_run, resized_frames

SIDECAR_KIND = "fusionservo-se3-estimator"
PARITY_FRAMES = 32


class _Estimator(torch.nn.Module):
    def __init__(self, net: torch.nn.Module):
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net.pose(x)


def estimator_input(rgb: np.ndarray, depth: np.ndarray, size: tuple[int, int], mask: np.ndarray | None = None) -> np.ndarray:
    """``(1, 4, h, w)`` float32 input of the exported estimator from one ``H×W×3`` uint8 frame and
    its ``H×W`` depth (metres, NaN unknown), resized to ``size`` = ``(h, w)`` as training does;
    ``(1, 5, h, w)`` with the object's ``H×W`` bool ``mask`` (a run with ``inputs="rgbdm"``)."""
    import cv2

    rgb, depth = np.asarray(rgb), np.asarray(depth, dtype=np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or depth.shape != rgb.shape[:2] \
            or (mask is not None and np.shape(mask) != depth.shape):
        raise ValueError(f"a frame is rgb H×W×3 uint8, depth and mask H×W; got {rgb.shape} {rgb.dtype}, {depth.shape}"
                         + ("" if mask is None else f", {np.shape(mask)}"))
    h, w = size
    small = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255
    d = np.nan_to_num(cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST), nan=0.0)
    extra = [] if mask is None else [cv2.resize(np.asarray(mask, dtype=np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)[None]]
    return np.concatenate([small.transpose(2, 0, 1), d[None], *extra]).astype(np.float32)[None]


def export_se3(run: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """Writes the run's estimator as ONNX (``RUN/export/pose.onnx``, or ``out``) with its sidecar; returns the file."""
    from ..learn.export import export_module

    run = Path(run)
    path = Path(out) if out is not None else run / "export" / "pose.onnx"
    meta, net = load_se3_run(run)
    size = tuple(meta["config"]["input_size"])
    demos = load_demos(meta["config"]["demos"])
    frames, K = resized_frames(demos, size)
    f = frames[0]
    k = min(PARITY_FRAMES, len(f["rgb"]))
    x = net.input_of(*(torch.tensor(f[key][:k]) for key in ("rgb", "depth", "mask")))
    parity = export_module(_Estimator(net), x, path, "onnx")
    write_json_atomic(path.with_name(path.name + ".json"), {
        "format_version": 1, "kind": SIDECAR_KIND, "file": path.name, "sha256": sha256_file(path), "run": str(run.resolve()),
        "input": {"name": "input", "shape": ["batch", net.channels, *size], "dtype": "float32",
                  "channels": "R, G, B in [0, 1]; depth in metres, 0 where unknown"
                              + ("; the object's mask, 1 on it and 0 elsewhere" if net.channels == 5 else "")},
        "mask_input": net.channels == 5,
        "output": {"name": "xi", "meaning": "twist (v, ω) of cTo: the object's pose in the camera frame, se3_exp of it"},
        "input_size": list(size), "demos_size": demos.meta["size"], "K_at_input_size": K.tolist(),
        "resize": "RGB area-averaged, depth nearest (fusionservo.se3.export.estimator_input)", "parity": parity})
    return path
