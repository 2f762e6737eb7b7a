"""The closed loop (seed 000 §4.3): UR5 kinematics (``sim``), servo episodes and their report
folder (``servo``), named scenarios (``scenarios``) and the report's figures (``report``).
Submodules are imported on first use.
"""

import importlib

_MODULES = ("sim", "servo", "scenarios", "report")


def __getattr__(name: str):
    if name in _MODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
