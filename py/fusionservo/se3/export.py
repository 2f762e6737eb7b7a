"""Export of a trained pose network for the loop, without torch: ``fusionservo se3 export --run RUN``
→ ``RUN/export/pose.onnx`` and its sidecar ``pose.onnx.json``.

The graph is the estimator only (:meth:`~.network.PoseUNet.pose`: encoder and head, no decoder):
``input`` ``(batch, 4, H, W)`` float32 at the run's input size — RGB in [0, 1] and the sensor
depth in metres with missing pixels as 0 (:func:`~.network.network_input`) — → ``xi``
``(batch, 6)``, the twist ``(v, ω)`` of ``cTo``. A frame of another size is resized first as
training did (RGB area-averaged, depth nearest; :func:`estimator_input`) and its ``K`` scaled the
same way. Before the file is moved into place onnxruntime runs it on the run's first frames and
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


def estimator_input(rgb: np.ndarray, depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``(1, 4, h, w)`` float32 input of the exported estimator from one ``H×W×3`` uint8 frame and
    its ``H×W`` depth (metres, NaN unknown), resized to ``size`` = ``(h, w)`` as training does."""
    import cv2

    rgb, depth = np.asarray(rgb), np.asarray(depth, dtype=np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8 or depth.shape != rgb.shape[:2]:
        raise ValueError(f"a frame is rgb H×W×3 uint8 and depth H×W; got {rgb.shape} {rgb.dtype} and {depth.shape}")
    h, w = size
    small = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255
    d = np.nan_to_num(cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST), nan=0.0)
    return np.concatenate([small.transpose(2, 0, 1), d[None]])[None]


def export_se3(run: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """Writes the run's estimator as ONNX (``RUN/export/pose.onnx``, or ``out``) with its sidecar; returns the file."""
    from ..learn.export import export_module
    from .network import network_input

    run = Path(run)
    path = Path(out) if out is not None else run / "export" / "pose.onnx"
    meta, net = load_se3_run(run)
    size = tuple(meta["config"]["input_size"])
    demos = load_demos(meta["config"]["demos"])
    frames, K = resized_frames(demos, size)
    f = frames[0]
    k = min(PARITY_FRAMES, len(f["rgb"]))
    x = network_input(torch.tensor(f["rgb"][:k]), torch.tensor(f["depth"][:k]))
    parity = export_module(_Estimator(net), x, path, "onnx")
    write_json_atomic(path.with_name(path.name + ".json"), {
        "format_version": 1, "kind": SIDECAR_KIND, "file": path.name, "sha256": sha256_file(path), "run": str(run.resolve()),
        "input": {"name": "input", "shape": ["batch", 4, *size], "dtype": "float32",
                  "channels": "R, G, B in [0, 1]; depth in metres, 0 where unknown"},
        "output": {"name": "xi", "meaning": "twist (v, ω) of cTo: the object's pose in the camera frame, se3_exp of it"},
        "input_size": list(size), "demos_size": demos.meta["size"], "K_at_input_size": K.tolist(),
        "resize": "RGB area-averaged, depth nearest (fusionservo.se3.export.estimator_input)", "parity": parity})
    return path
