"""Learning the policies: training configs and presets (``config``), the run folder
(``run_folder``), the training loop (``train``), offline evaluation (``evaluate``), export for the
loop (``export``) and ablation grids (``ablate``). Submodules are imported on first use.
"""

import importlib

_MODULES = ("config", "run_folder", "train", "evaluate", "export", "ablate")


def __getattr__(name: str):
    if name in _MODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
