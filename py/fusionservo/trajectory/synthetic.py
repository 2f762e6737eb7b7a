"""Synthetic demonstrations with a known trajectory and known time warps, and their scoring.

A smooth 6-D twist trajectory ``ξ*(s)``, ``s ∈ [0, 1]`` (a few sinusoids; ``‖ω‖`` up to ≈ 1.4 rad
so the composition and additive models differ), is sampled by ``K`` demonstrations, each at its
own speed (uniform in ``speeds``), with a slow speed wobble and one dwell (the demonstrator pauses
for a few samples), plus Gaussian noise of known standard deviation.

How hidden time relates to true time: the hidden index is not true time (its time base is itself
learned, Coates et al. §3), so a hidden index ``t`` is given the true time its aligned samples
have, ``s(t) = mean_k interp(t, τ^k, s^k)``. A nominal is scored against ``ξ*(s(t))``; an
alignment ``τ^k`` is scored leave-one-out: the true time the *other* demonstrations give
``τ^k_j`` is converted back into samples of demonstration ``k`` and compared with ``j``.
The alignment is fitted to the noisy samples, so ``s(t)`` absorbs part of the noise along the
path; :func:`path_rms` (distance to the curve, timing ignored) scores every estimate alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

_AMPLITUDE = np.array([0.15, 0.10, 0.12, 0.8, 0.6, 0.7])
_FREQUENCY = np.array([1.0, 1.5, 0.75, 1.25, 1.0, 0.5])
_PHASE = np.array([0.0, 1.0, 2.0, 0.5, 1.5, 2.5])
_OFFSET = np.array([0.3, -0.1, 0.5, 0.2, -0.3, 0.4])


def truth(s: np.ndarray) -> np.ndarray:
    """``ξ*(s)`` ``(..., 6)`` at true times ``s`` ``(...)`` in ``[0, 1]``."""
    s = np.asarray(s, dtype=float)[..., None]
    return _OFFSET + _AMPLITUDE * np.sin(2 * np.pi * _FREQUENCY * s + _PHASE)


@dataclass(frozen=True)
class Synthetic:
    """``demos`` (``N_k×6`` noisy samples), ``true_times`` (``s`` of each sample, non-decreasing, 0 to 1)
    and the noise's standard deviation ``noise_std`` ``(6,)``."""

    demos: list[np.ndarray]
    true_times: list[np.ndarray]
    noise_std: np.ndarray


def _warp(rng: np.random.Generator, frames: int, speeds: tuple[float, float], dwell: tuple[int, int], wobble: float) -> np.ndarray:
    moving = int(round(frames / rng.uniform(*speeds)))
    u = np.linspace(0.0, 1.0, moving)
    a = rng.uniform(-wobble, wobble)
    s = u + a * np.sin(2 * np.pi * u) / (2 * np.pi)  # ds/du = 1 + a·cos 2πu > 0
    at = rng.integers(moving // 5, 4 * moving // 5)
    return np.insert(s, at, np.full(rng.integers(dwell[0], dwell[1] + 1), s[at]))


def warped_demonstrations(rng: np.random.Generator, count: int, frames: int, noise_std: Sequence[float],
                          speeds: tuple[float, float] = (0.7, 1.4), dwell: tuple[int, int] = (2, 5),
                          wobble: float = 0.15) -> Synthetic:
    """``count`` demonstrations of about ``frames / speed`` samples each.

    Warps are redrawn until every demonstration fits ``T = round(2·mean N_k)`` hidden steps of
    1–3 per sample (``N_k ≤ T ≤ 3N_k − 2``), which speeds of 0.7–1.4× do not always do.
    """
    std = np.asarray(noise_std, dtype=float)
    for _ in range(1000):
        times = [_warp(rng, frames, speeds, dwell, wobble) for _ in range(count)]
        n = np.array([len(t) for t in times])
        T = int(round(2 * n.mean()))
        if np.all(n <= T) and np.all(3 * n - 2 >= T):
            break
    else:
        raise ValueError(f"no warps of speeds {speeds} fit T = 2·mean N_k in 1000 draws")
    demos = [truth(t) + rng.normal(size=(len(t), 6)) * std for t in times]
    return Synthetic(demos, times, std)


def hidden_true_time(alignment: Sequence[np.ndarray], true_times: Sequence[np.ndarray], T: int) -> np.ndarray:
    """``s(t)`` ``(T,)``: the mean over demonstrations of the true time interpolated at hidden index ``t``."""
    grid = np.arange(T, dtype=float)
    return np.mean([np.interp(grid, tau, s) for tau, s in zip(alignment, true_times)], 0)


def nominal_rms(nominal: np.ndarray, alignment: Sequence[np.ndarray], true_times: Sequence[np.ndarray]) -> float:
    """RMS over ``t`` and the 6 coordinates of ``nominal[t] − ξ*(s(t))``."""
    s = hidden_true_time(alignment, true_times, len(nominal))
    return float(np.sqrt(np.mean((nominal - truth(s)) ** 2)))


def path_rms(trajectory: np.ndarray, samples: int = 20001) -> float:
    """RMS per coordinate of the distance from each row of ``trajectory`` ``(n, 6)`` to the curve ξ*
    (nearest of ``samples`` points): blind to timing, so it scores an estimate whose time base
    differs from the truth's by its shape alone."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(truth(np.linspace(0.0, 1.0, samples))).query(trajectory)
    return float(np.sqrt(np.mean(d**2) / 6))


def _samples_at(s_k: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The first and last fractional sample indices of a demonstration (true times ``s_k``,
    non-decreasing) at true times ``s``; they differ where it dwells at ``s``."""
    j = np.arange(len(s_k), dtype=float)

    def edge(side: str) -> np.ndarray:
        i = np.clip(np.searchsorted(s_k, s, side), 1, len(s_k) - 1)
        lo, hi = s_k[i - 1], s_k[i]
        frac = np.clip((s - lo) / np.where(hi > lo, hi - lo, 1.0), 0.0, 1.0)
        return j[i - 1] + frac

    return edge("left"), edge("right")


def alignment_errors(alignment: Sequence[np.ndarray], true_times: Sequence[np.ndarray], T: int) -> list[np.ndarray]:
    """Per demonstration, the error of each sample's hidden index in samples of that demonstration.

    Sample ``j`` of demonstration ``k`` at hidden ``τ^k_j`` gets the true time ``s_{−k}(τ^k_j)``
    from the other demonstrations' alignments; the error is the distance from ``j`` to the samples
    of demonstration ``k`` at that true time (0 inside a dwell at that time). Needs ``K ≥ 2``.
    """
    if len(alignment) < 2:
        raise ValueError(f"alignment errors need at least 2 demonstrations, got {len(alignment)}")
    out = []
    for k, (tau, s_k) in enumerate(zip(alignment, true_times)):
        others = [i for i in range(len(alignment)) if i != k]
        s = hidden_true_time([alignment[i] for i in others], [true_times[i] for i in others], T)[tau]
        first, last = _samples_at(s_k, s)
        j = np.arange(len(tau))
        out.append(np.maximum.reduce([first - j, j - last, np.zeros(len(j))]))
    return out
