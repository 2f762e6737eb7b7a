"""Calibration of the real set-up: the eye-in-hand camera mount (``hand_eye``) and synthetic
calibration pairs from the simulator's UR5 and mount to check it on (``synthetic``). Submodules
are imported on first use (OpenCV loads only when a calibration runs)."""

import importlib

_MODULES = ("hand_eye", "synthetic")


def __getattr__(name: str):
    if name in _MODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
