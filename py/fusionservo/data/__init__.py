"""The synthetic dataset of seed 000 §3: a scene (real photograph on a plane), the pose sampler,
the pair index and splits, the dataset folder on disk, and its PyTorch view.

Submodules, imported on first use: ``scene``, ``sampler``, ``pairs``, ``dataset``, ``torch_data``.
"""

import importlib

_MODULES = ("scene", "sampler", "pairs", "dataset", "torch_data")


def __getattr__(name: str):
    if name in _MODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
