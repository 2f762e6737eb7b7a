"""Learned visual-servoing policies loaded from exported files, for the closed loop.

``load_policy(path)`` opens a ``.onnx`` (onnxruntime, CPUExecutionProvider) or ``.pt``
(TorchScript) file written by :func:`fusionservo.learn.export.export`, together with its JSON sidecar,
and returns a :class:`Policy`: ``policy(current_rgb, desired_rgb, maps) → (6,)`` twist
``(vx, vy, vz, ωx, ωy, ωz)`` in m/s and rad/s in the current camera frame.

Inputs, checked against the sidecar with a ``ValueError`` that says what was expected:

- ``current_rgb``, ``desired_rgb``: ``H×W×3`` uint8 at the training dataset's image size;
- ``maps``: for a policy trained with maps, ``{name: (current_map, desired_map)}`` with exactly
  the trained map names (a kind, or ``KIND@VARIANT``), each map uint8 ``C×H×W`` (or ``H×W`` for one-channel kinds) as
  :mod:`fusionservo.maps` stores them; ``None`` or ``{}`` for a policy without maps.
  :meth:`Policy.maps_of` computes them for one image with the trained parameters.

Loading an ``.onnx`` policy imports neither torch nor the training code. The input is assembled
by :func:`fusionservo.maps.stack.stack_input`, as in training, in the channel order ``[I1 = desired, I2 = current, A1 = maps of
the desired image, A2 = maps of the current image]`` (kinds in the trained order), divided by 255.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ._io import read_json, sha256_file
from .maps.stack import record_name, stack_input

#: Version of the JSON sidecar ``<file>.json`` written beside every exported policy.
SIDECAR_VERSION = 1


def sidecar_path(model_path: str | os.PathLike) -> Path:
    """Where the JSON description of an exported model lives: ``<file>.json``."""
    p = Path(model_path)
    return p.with_name(p.name + ".json")


#: Sidecar keys a policy is loaded from, beside ``kind`` and ``format_version``, and their JSON types.
SIDECAR_KEYS = {"use_images": bool, "in_channels": int, "image_size": list, "map_specs": list}


def _check_sidecar(spec: object, side: Path) -> dict:
    """``spec`` if it is a policy sidecar this version reads, else a ``ValueError`` naming ``side``."""
    if not isinstance(spec, dict):
        raise ValueError(f"{side} must hold a JSON object (a fusionservo policy sidecar), got a JSON {type(spec).__name__}")
    if spec.get("kind") != "fusionservo-policy" or spec.get("format_version") != SIDECAR_VERSION:
        raise ValueError(f"{side} is not a fusionservo policy sidecar of format_version {SIDECAR_VERSION}")
    missing = [k for k in SIDECAR_KEYS if k not in spec]
    if missing:
        raise ValueError(f"{side} lacks {', '.join(missing)}: export the run again with `fusionservo export`")
    wrong = [k for k, t in SIDECAR_KEYS.items() if type(spec[k]) is not t]  # `type is`: JSON true is no int
    if not wrong and not (len(spec["image_size"]) == 2 and all(type(v) is int and v > 0 for v in spec["image_size"])):
        wrong = ["image_size"]
    if not wrong and not all(isinstance(m, dict) and {"kind", "params"} <= set(m) and type(m.get("channels")) is int
                             for m in spec["map_specs"]):
        wrong = ["map_specs"]
    if wrong:
        raise ValueError(f"{side} has a malformed {', '.join(wrong)}: export the run again with `fusionservo export`")
    channels = 6 * spec["use_images"] + 2 * sum(m["channels"] for m in spec["map_specs"])
    if spec["in_channels"] != channels:
        raise ValueError(f"{side} records {spec['in_channels']} input channels, but its images and maps make {channels}")
    return spec


class Policy:
    """A loaded exported network with the spec it was trained with; call it on one image pair."""

    def __init__(self, path: str | os.PathLike, threads: int | None = None):
        path = Path(path)
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise ValueError(f"threads must be an integer ≥ 1 or None, got {threads!r}")
        if not path.is_file():
            raise FileNotFoundError(f"policy file not found: {path}")
        if path.suffix not in (".onnx", ".pt"):
            raise ValueError(f"policy file must be .onnx (onnxruntime) or .pt (TorchScript), got {path.name}")
        side = sidecar_path(path)
        spec = _check_sidecar(read_json(side, f"{path} has no sidecar {side.name}: export it with `fusionservo export`, "
                                              "which records the map spec the network was trained with"), side)
        if not spec["use_images"]:
            raise ValueError(f"{path} is a maps-only network (seed 001 Fig. 5, first stage), not a servoing policy")
        if "sha256" in spec and sha256_file(path) != spec["sha256"]:
            raise ValueError(f"{path} is not the model its sidecar {side.name} describes (its sha256 differs): "
                             "the file was replaced or damaged; export the run again")
        self.path, self.spec = path, spec
        self.image_size = tuple(spec["image_size"])
        self.map_specs = list(spec["map_specs"])
        self.maps = [record_name(m) for m in self.map_specs]
        self._run = self._onnx(threads) if path.suffix == ".onnx" else self._torchscript(threads)
        self._probe()

    def _probe(self) -> None:
        """Runs the network once on the input its sidecar records, so that a model that does not take
        it (swapped, or another run's) is refused at load, not at every step of every episode."""
        x = np.zeros((1, int(self.spec["in_channels"]), *self.image_size), np.float32)
        try:
            y = np.asarray(self._run(x))
        except Exception as e:  # onnxruntime and torch raise their own types for a wrong input shape
            raise ValueError(f"{self.path} does not take the input its sidecar records, shape {x.shape}: "
                             f"{str(e).splitlines()[0][:200]}") from None
        if y.shape != (1, 6):
            raise ValueError(f"{self.path} returns shape {y.shape} for one input; a policy returns (1, 6) twists")

    def _onnx(self, threads: int | None):
        import onnxruntime as ort

        options = ort.SessionOptions()
        if threads is not None:
            options.intra_op_num_threads = threads
        try:
            session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own types for unreadable models
            raise ValueError(f"{self.path} is not a loadable ONNX model: {str(e).splitlines()[0][:200]}") from None
        name = session.get_inputs()[0].name
        return lambda x: session.run(None, {name: x})[0]

    def _torchscript(self, threads: int | None):
        import warnings

        import torch

        if threads is not None:
            torch.set_num_threads(threads)  # torch has one intra-op pool per process

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", FutureWarning)  # torch.jit is deprecated upstream, still supported
                module = torch.jit.load(str(self.path), map_location="cpu").eval()
        except Exception as e:  # torch raises RuntimeError variants for corrupt archives
            raise ValueError(f"{self.path} is not a loadable TorchScript file: {str(e).splitlines()[0][:200]}") from None

        def run(x: np.ndarray) -> np.ndarray:
            with torch.inference_mode():
                return module(torch.from_numpy(x)).numpy()

        return run

    def _image(self, image: np.ndarray, name: str) -> np.ndarray:
        a = np.asarray(image)
        want = (*self.image_size, 3)
        if a.dtype != np.uint8:
            raise ValueError(f"{name} must be uint8 RGB of shape {want}, got dtype {a.dtype}")
        if a.shape != want:
            raise ValueError(f"{name} must have shape {want} (the training images' H×W×3), got {a.shape}")
        return a

    def _map(self, m: np.ndarray, kind: str, channels: int, which: str) -> np.ndarray:
        a = np.asarray(m)
        if a.ndim == 2 and channels == 1:
            a = a[None]
        want = (channels, *self.image_size)
        if a.dtype != np.uint8 or a.shape != want:
            raise ValueError(f"{which} map of {kind!r} must be uint8 of shape {want}"
                             f"{' or ' + str(self.image_size) if channels == 1 else ''}, got {a.dtype} {a.shape}")
        return a

    def input_array(self, current_rgb: np.ndarray, desired_rgb: np.ndarray,
                    maps: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None) -> np.ndarray:
        """The network input ``(1, C, H, W)`` float32 in the training channel order."""
        maps = dict(maps or {})
        if sorted(maps) != sorted(self.maps):
            missing, extra = sorted(set(self.maps) - set(maps)), sorted(set(maps) - set(self.maps))
            raise ValueError(f"this policy was trained with maps {self.maps or 'none'}; "
                             + (f"missing {missing}" if missing else "") + ("; " if missing and extra else "")
                             + (f"unexpected {extra}" if extra else ""))
        pairs = {}
        for spec in self.map_specs:
            kind = record_name(spec)
            value = maps[kind]
            if not (isinstance(value, (tuple, list)) and len(value) == 2):
                raise ValueError(f"maps[{kind!r}] must be a pair (current_map, desired_map)")
            pairs[kind] = (self._map(value[0], kind, int(spec["channels"]), "current"),
                           self._map(value[1], kind, int(spec["channels"]), "desired"))
        x = stack_input(self._image(desired_rgb, "desired_rgb"), self._image(current_rgb, "current_rgb"),
                        [pairs[k][1] for k in self.maps], [pairs[k][0] for k in self.maps])
        return (x.astype(np.float32) / np.float32(255.0))[None]

    def maps_of(self, rgb: np.ndarray) -> dict[str, np.ndarray]:
        """The trained maps ``{name: C×H×W uint8}`` of one RGB image, with the trained parameters."""
        from .maps import MapSpec
        from .maps.moments import MomentNormalization
        from .maps.store import finish

        image = self._image(rgb, "rgb")
        out = {}
        for spec in self.map_specs:
            norm = MomentNormalization.from_dict(spec["normalization"]) if spec.get("normalization") else None
            out[record_name(spec)] = finish(MapSpec(spec["kind"], spec["params"]).compute(image[None]), norm)[0]
        return out

    def __call__(self, current_rgb: np.ndarray, desired_rgb: np.ndarray,
                 maps: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
                 antisymmetric: bool = False) -> np.ndarray:
        """The twist ``(6,)`` float64 that drives the camera from ``current_rgb`` towards ``desired_rgb``.

        ``antisymmetric``: ``(f(current, desired) − f(desired, current)) / 2``, one batch of two. The
        label law from the desired to the current view is the negated twist to first order
        (``TΔ⁻¹``: ``t_h → −Rᵀt_h``, ``θu → −θu``), so this keeps what the network learned and
        removes any output it gives for two identical views: the steady bias that leaves the loop
        short of the goal (e.g. ωz ≈ −6e-3 rad/s, 1.5° at λ = 0.25, for one ``servo``-preset run).
        """
        x = self.input_array(current_rgb, desired_rgb, maps)
        if not antisymmetric:
            return np.asarray(self._run(x)[0], np.float64)
        swapped = {k: (d, c) for k, (c, d) in dict(maps or {}).items()}
        both = self._run(np.concatenate([x, self.input_array(desired_rgb, current_rgb, swapped)]))
        return (np.asarray(both[0], np.float64) - np.asarray(both[1], np.float64)) / 2


def load_policy(path: str | os.PathLike, threads: int | None = None) -> Policy:
    """Loads an exported ``.onnx`` or ``.pt`` policy and its sidecar (see the module docstring);
    ``threads``: the network's intra-op threads (``None``: the runtime's default, one per core)."""
    return Policy(path, threads)
