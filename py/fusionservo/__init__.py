"""fusionservo: deep-learning visual servoing with early fusion.

The package is laid out by pipeline stage; every subpackage is imported on first use, so that
``import fusionservo`` stays light and running an ONNX policy never loads torch:

- :mod:`fusionservo.geometry` — SE(3), Euler ZYX, θu, label / PBVS / IBVS laws, plane homography.
- :mod:`fusionservo.data` — the scene, the pose sampler, pairs and the synthetic dataset of
  seed 000 §3 (``data.scene``, ``data.sampler``, ``data.pairs``, ``data.dataset``) and its PyTorch
  view (``data.torch_data``).
- :mod:`fusionservo.maps` — early-fusion maps (points, segmentation, image moments), their store,
  and ``maps.stack``, the one builder of the fused input ``[I1, I2, A1…, A2…]``.
- :mod:`fusionservo.models` — the CNNs; :mod:`fusionservo.learn` — training (``learn.config``,
  ``learn.run_folder``, ``learn.train``), ``learn.evaluate``, ``learn.export``, ``learn.ablate``.
- :mod:`fusionservo.policy` — an exported network as a callable, torch-free for ``.onnx``.
- :mod:`fusionservo.loop` — the closed loop: ``loop.sim`` (UR5 kinematics), ``loop.servo``,
  ``loop.scenarios``, ``loop.report``.
- :mod:`fusionservo.demo`, :mod:`fusionservo.cli` — the main job and the command line.

The flat module names of release 0.1 (``fusionservo.train``, ``fusionservo.scene``, …) still
import, with a ``DeprecationWarning`` naming the new place; they go in the next release.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings
from typing import Any

_SUBPACKAGES = {"geometry", "data", "maps", "models", "learn", "policy", "loop", "demo", "cli"}

#: Release 0.1's flat modules and where they live now.
MOVED = {
    "scene": "data.scene", "sampler": "data.sampler", "pairs": "data.pairs", "dataset": "data.dataset",
    "torch_data": "data.torch_data", "train": "learn.train", "evaluate": "learn.evaluate",
    "export": "learn.export", "ablate": "learn.ablate", "sim": "loop.sim", "servo": "loop.servo",
    "report": "loop.report", "scenarios": "loop.scenarios", "cli_learning": "cli.learning",
}


def _moved(name: str) -> types.ModuleType:
    new = f"{__name__}.{MOVED[name]}"
    warnings.warn(f"fusionservo.{name} moved to {new}; the old name goes in the next release",
                  DeprecationWarning, stacklevel=3)
    return importlib.import_module(new)


class _Alias(types.ModuleType):
    """``fusionservo.<old>`` as its own module object that forwards every attribute to the new module."""

    def __init__(self, name: str, target: types.ModuleType):
        super().__init__(name, target.__doc__)
        self.__dict__["_target"] = target

    def __getattr__(self, attr: str) -> Any:
        return getattr(self.__dict__["_target"], attr)

    def __dir__(self) -> list[str]:
        return dir(self.__dict__["_target"])


class _MovedFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Makes ``import fusionservo.train`` and ``from fusionservo.train import X`` keep working."""

    def find_spec(self, fullname, path, target=None):
        prefix, _, leaf = fullname.rpartition(".")
        if prefix == __name__ and leaf in MOVED:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        return _Alias(spec.name, _moved(spec.name.rpartition(".")[2]))

    def exec_module(self, module):
        return None


if not any(isinstance(f, _MovedFinder) for f in sys.meta_path):
    sys.meta_path.append(_MovedFinder())


def _version() -> str:
    """The installed distribution's version, i.e. pyproject.toml's (the one place it is written)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(__name__)
    except PackageNotFoundError:
        raise AttributeError("fusionservo.__version__: the package is not installed (no distribution metadata); "
                             "install it with `maturin develop` or from its wheel") from None


def __getattr__(name: str) -> Any:
    if name == "__version__":
        return _version()
    if name in _SUBPACKAGES:
        return importlib.import_module(f"{__name__}.{name}")
    if name in MOVED:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module 'fusionservo' has no attribute {name!r}")


__all__ = sorted(_SUBPACKAGES) + ["__version__"]
