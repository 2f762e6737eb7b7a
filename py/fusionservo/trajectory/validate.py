"""Checks of the demonstrations every entry point of :mod:`fusionservo.trajectory` takes."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def check_demos(demos: Sequence[np.ndarray]) -> list[np.ndarray]:
    """``demos`` as a list of float64 ``N_k×6`` arrays (``N_k ≥ 2``); :class:`ValueError` naming the bad one."""
    if isinstance(demos, np.ndarray):
        raise ValueError(f"demos must be a list of N×6 arrays, got one array of shape {demos.shape}; pass [array]")
    demos = list(demos)
    if not demos:
        raise ValueError("need at least 1 demonstration, got 0")
    out = []
    for k, d in enumerate(demos):
        a = np.asarray(d)
        if a.ndim != 2 or a.shape[1] != 6 or a.dtype.kind not in "fiu" or not np.all(np.isfinite(a)):
            raise ValueError(f"demonstration {k} must be N×6 finite floats, got {a.shape} {a.dtype}")
        if len(a) < 2:
            raise ValueError(f"demonstration {k} must have at least 2 samples, got {len(a)}")
        out.append(a.astype(np.float64))
    return out
