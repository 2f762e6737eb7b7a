"""Dynamic time warping: the step-constrained alignment of trajectory learning and the classic one.

:func:`align_steps` is Coates, Abbeel & Ng (2008) §3.2's time-index update: observed sample ``j``
of a demonstration sits at hidden step ``τ_j``, ``τ_0 = 0``, ``τ_{N−1} = T − 1`` (both ends of
every demonstration are the ends of the task), and ``τ_{j+1} − τ_j ∈ {1, 2, 3}`` with probabilities
``d = (d_1, d_2, d_3)``. It minimizes ``Σ_j cost[j, τ_j] − Σ_j log d_{τ_{j+1} − τ_j}``, one row of
array operations per sample. :func:`dtw_path` is the textbook DTW with steps (1, 0), (0, 1),
(1, 1) for the "align to one demonstration, then average" baseline.
"""

from __future__ import annotations

import numpy as np

#: The hidden steps a sample may advance.
STEPS = (1, 2, 3)


def align_steps(cost: np.ndarray, log_d: np.ndarray) -> np.ndarray:
    """The hidden index ``τ`` ``(N,)`` (strictly increasing ints, ``0 … T − 1``) minimizing
    ``Σ_j cost[j, τ_j] − Σ_j log_d[τ_{j+1} − τ_j − 1]`` for ``cost`` ``(N, T)`` and ``log_d`` ``(3,)``.

    Needs ``N − 1 ≤ T − 1 ≤ 3·(N − 1)``; :class:`ValueError` otherwise.
    """
    N, T = cost.shape
    if not N - 1 <= T - 1 <= 3 * (N - 1):
        raise ValueError(f"{N} samples cannot span {T} hidden steps with steps of 1–3 (need {N} ≤ {T} ≤ {3 * N - 2})")
    # D[j, t]: the cheapest way for samples 0…j to end at hidden step t; padded on the left with
    # three infinities so the predecessor t − s is a view.
    D = np.full((N, T + 3), np.inf)
    D[0, 3] = cost[0, 0]
    for j in range(1, N):
        prev = D[j - 1]
        best = np.minimum(np.minimum(prev[2:-1] - log_d[0], prev[1:-2] - log_d[1]), prev[:-3] - log_d[2])
        D[j, 3:] = best + cost[j]
    tau = np.empty(N, np.int64)
    tau[-1] = T - 1
    for j in range(N - 1, 0, -1):
        # the predecessor is recomputed on the path only: the same floats as the forward pass
        t = tau[j] + 3
        tau[j - 1] = tau[j] - 1 - int(np.argmin(D[j - 1, t - 1:t - 4:-1] - log_d))
    return tau


def dtw_path(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns ``(i, j)`` of the minimum-cost monotone path from ``(0, 0)`` to
    ``(N − 1, M − 1)`` through ``cost`` ``(N, M)`` with steps (1, 0), (0, 1), (1, 1).

    Each row is one array operation: within a row ``D[i, j] = c[i, j] + min(a_j, D[i, j − 1])``
    with ``a_j = min(D[i − 1, j − 1], D[i − 1, j])``, i.e. ``D[i, j] = S_j + min_{k ≤ j}(a_k − S_{k−1})``
    with the row's prefix sums ``S`` — a running minimum.
    """
    N, M = cost.shape
    D = np.empty((N, M))
    D[0] = np.cumsum(cost[0])
    for i in range(1, N):
        a = np.minimum(D[i - 1], np.concatenate([[np.inf], D[i - 1, :-1]]))
        S = np.cumsum(cost[i])
        D[i] = S + np.minimum.accumulate(a - (S - cost[i]))
    i, j = N - 1, M - 1
    rows, cols = [i], [j]
    while i or j:
        if i == 0:
            j -= 1
        elif j == 0:
            i -= 1
        else:
            step = int(np.argmin([D[i - 1, j - 1], D[i - 1, j], D[i, j - 1]]))
            i, j = (i - 1, j - 1) if step == 0 else (i - 1, j) if step == 1 else (i, j - 1)
        rows.append(i)
        cols.append(j)
    return np.array(rows[::-1]), np.array(cols[::-1])
