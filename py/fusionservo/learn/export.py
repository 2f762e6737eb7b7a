"""Export of a trained run for the closed loop: ONNX (onnxruntime) or TorchScript.

``export(run, format)`` writes ``RUN/export/model.onnx`` or ``RUN/export/model.pt`` (or ``out``)
from the run's best weights, with a JSON sidecar ``<file>.json`` that
:func:`fusionservo.policy.load_policy` reads: architecture, input size, the dataset's image size,
the map spec (kinds, parameters, moment normalization), the channel order, the input
normalization and label standardization already folded into the graph, and the parity check.

The exported graph is the whole :class:`~fusionservo.models.FusionNet`: ``input``
``(batch, C, H, W)`` float32 in [0, 1] → ``twist`` ``(batch, 6)`` in m/s and rad/s. ONNX has a
dynamic batch dimension. Before the file is moved into place, the export is run by onnxruntime
(CPUExecutionProvider) or loaded back by TorchScript on the first 100 test inputs of the run's
dataset and compared with torch eager; max |Δ| must be below 1e-4, or nothing is written.
:func:`export_module` does the same for any network and inputs.
"""

from __future__ import annotations

import os
import uuid
import warnings
from pathlib import Path

import numpy as np
import torch

from ..data.dataset import load as load_dataset
from .._io import sha256_file, write_json_atomic
from ..geometry import TWIST_CHANNELS
from ..policy import SIDECAR_VERSION, sidecar_path
from .run_folder import load_pt, load_run
from .train import open_pairs

FORMATS = {"onnx": "model.onnx", "torchscript": "model.pt"}
PARITY_INPUTS = 100
PARITY_ATOL = 1e-4
ONNX_OPSET = 17


def _check_out(path: str | os.PathLike | None, format: str, folder: Path | None = None) -> Path:
    """``path`` (``None``: the format's file in ``folder``) if ``format`` is known and the name ends
    in its extension, by which loaders open it."""
    if format not in FORMATS:
        raise ValueError(f"format must be one of {tuple(FORMATS)}, got {format!r}")
    path, suffix = Path(path) if path is not None else folder / FORMATS[format], Path(FORMATS[format]).suffix
    if path.suffix != suffix:
        raise ValueError(f"output file {path} must end in {suffix} for the {format} format (policies are loaded by "
                         f"their extension), got {path.suffix or 'no extension'}")
    return path


def _parity_inputs(meta: dict, n: int) -> torch.Tensor:
    cfg = meta["config"]
    ds = load_dataset(cfg["data"])
    k = min(n, len(ds.pairs("test")))
    data = open_pairs(cfg, "test", indices=np.arange(k), dataset=ds)
    return torch.stack([data[i][0] for i in range(k)])


def _export_onnx(model: torch.nn.Module, x: torch.Tensor, path: Path) -> np.ndarray:
    import onnx
    import onnxruntime as ort

    with warnings.catch_warnings():
        # torch names the TorchScript-based exporter legacy; it is the one that needs no onnxscript.
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (x[:1],), str(path), input_names=["input"], output_names=["twist"],
                          dynamic_axes={"input": {0: "batch"}, "twist": {0: "batch"}}, opset_version=ONNX_OPSET,
                          dynamo=False)
    onnx.checker.check_model(onnx.load(str(path)))
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session.run(None, {"input": x.numpy()})[0]


def _export_torchscript(model: torch.nn.Module, x: torch.Tensor, path: Path) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torch.jit is deprecated upstream but still what libtorch loads
        traced = torch.jit.trace(model, (x[:1],), check_trace=False)
        traced.save(str(path))
        loaded = torch.jit.load(str(path), map_location="cpu")
    with torch.no_grad():
        return loaded(x).numpy()


def export_module(model: torch.nn.Module, inputs: torch.Tensor, path: str | os.PathLike, format: str = "onnx",
                  label_std: np.ndarray | None = None) -> dict:
    """Writes ``model`` (eval mode, CPU) to ``path`` as ``format`` if it matches torch on ``inputs``.

    The file is written under a temporary name, run back (onnxruntime, or ``torch.jit.load``) on
    the whole batch ``inputs`` and moved into place only if max |Δ| < :data:`PARITY_ATOL`;
    otherwise ``RuntimeError`` and nothing is written. Returns the parity record.
    """
    path = _check_out(path, format)
    path.parent.mkdir(parents=True, exist_ok=True)
    model = model.cpu().eval()
    with torch.no_grad():
        reference = model(inputs).numpy()
    tmp = path.with_name(f".{path.stem}.{uuid.uuid4().hex[:8]}{path.suffix}")
    try:
        got = (_export_onnx if format == "onnx" else _export_torchscript)(model, inputs, tmp)
        delta = np.abs(got - reference)
        if not delta.max() < PARITY_ATOL:
            raise RuntimeError(f"{format} export differs from torch by max |Δ| = {delta.max():.3g} on "
                               f"{len(inputs)} inputs (limit {PARITY_ATOL}); nothing written")
        os.replace(tmp, path)
    except OSError as e:  # it names the hidden temporary file, not the user's
        raise OSError(f"cannot write {path}: {e.strerror or e}") from None
    finally:
        tmp.unlink(missing_ok=True)
    scale = np.ones(6) if label_std is None else np.asarray(label_std)
    return {"n_inputs": len(inputs), "max_abs_diff": float(delta.max()),
            "max_abs_diff_over_label_std": float((delta / scale).max()), "atol": PARITY_ATOL,
            "reference": "torch eager float32",
            "runtime": "onnxruntime CPUExecutionProvider" if format == "onnx" else "torch.jit.load"}


def export(run: str | os.PathLike, format: str = "onnx", out: str | os.PathLike | None = None) -> Path:
    """Exports the best model of ``run`` as ``format`` (``"onnx"`` or ``"torchscript"``); returns the file."""
    run = Path(run)
    path = _check_out(out, format, run / "export")
    meta, model = load_run(run)
    x = _parity_inputs(meta, PARITY_INPUTS)
    parity = export_module(model, x, path, format, meta["derived"]["label_standardization"]["std"])
    cfg, derived = meta["config"], meta["derived"]
    best = load_pt(run / "best.pt", "model")
    sidecar = {
        "format_version": SIDECAR_VERSION, "kind": "fusionservo-policy", "format": format, "file": path.name,
        "sha256": sha256_file(path), "arch": cfg["arch"], "in_channels": derived["in_channels"],
        "input_size": cfg["input_size"], "image_size": derived["dataset"]["image_size"],
        "use_images": cfg["use_images"], "maps": cfg["maps"], "map_specs": derived["map_specs"],
        "channel_order": derived["channel_order"],
        "input": {"name": "input", "shape": ["batch", derived["in_channels"], *derived["dataset"]["image_size"]],
                  "dtype": "float32", "range": "[0, 1]: uint8 images and maps divided by 255",
                  "order": "I1 = desired RGB, I2 = current RGB, A1 = maps of I1, A2 = maps of I2"},
        "output": {"name": "twist", "channels": list(TWIST_CHANNELS), "units": "m/s and rad/s, current camera frame"},
        "input_normalization": derived["input_normalization"], "label_standardization": derived["label_standardization"],
        "label_lambda": cfg["lam"] if cfg["lam"] is not None else derived["dataset"]["lambda"],
        "run": str(run.resolve()), "best_epoch": best["epoch"], "best_val_loss": best["val_loss"],
        "parity": parity,
    }
    write_json_atomic(sidecar_path(path), sidecar)
    return path
