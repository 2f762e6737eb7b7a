"""The "align to one demonstration, then average" baseline that trajectory learning is compared with.

Each demonstration is aligned to the reference one by classic DTW (:func:`.alignment.dtw_path`,
squared Euclidean cost on the twist coordinates); every reference sample is averaged with the
mean of the samples matched to it in each other demonstration. The result lives on the
reference's own time base, so it inherits that demonstration's noise and timing (Coates, Abbeel &
Ng 2008 §5 use it as their comparison).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .alignment import dtw_path
from .validate import check_demos


def dtw_average(demos: Sequence[np.ndarray], reference: int = 0) -> np.ndarray:
    """The ``N_ref×6`` average of ``demos`` (``N_k×6`` twist coordinates) aligned to ``demos[reference]``."""
    ys = check_demos(demos)
    if not 0 <= reference < len(ys):
        raise ValueError(f"reference must index one of the {len(ys)} demonstrations, got {reference}")
    ref = ys[reference]
    total = ref.copy()
    for k, y in enumerate(ys):
        if k == reference:
            continue
        cost = np.sum((ref[:, None, :] - y[None, :, :]) ** 2, -1)
        i, j = dtw_path(cost)
        counts = np.bincount(i, minlength=len(ref))
        total += np.stack([np.bincount(i, y[j, c], len(ref)) for c in range(6)], 1) / counts[:, None]
    return total / len(ys)
