"""Trajectory learning of SE(3) pose trajectories in a chart about a reference trajectory.

Twist coordinates ``vee(log g)`` of a whole task have no continuous chart once the object turns
through π (the principal log jumps by ≈ 2π in ω; unwrapped, ``V(ω)`` is singular at |ω| = 2π).
:func:`learn_poses` therefore learns the deviation from a reference trajectory ``g_ref(t)``, one
pose per hidden step: a sample ``g^k_j`` at hidden step ``τ`` is observed as
``y^k_j = vee(log(g_ref(τ)⁻¹·g^k_j))``, small wherever the demonstrations stay near the reference
at their aligned times, and the hidden trajectory ``z`` of :func:`.learn.learn` is the deviation,
so the nominal pose is ``g_ref(t)·exp(ẑ_t)``. The model of :mod:`.learn` is unchanged, with two
consequences of the chart written into the E- and DTW steps: a sample's coordinates depend on the
hidden step it is aligned to (recomputed whenever the alignment changes), and the DTW cost of
sample ``j`` at step ``t`` uses ``log(g_ref(t)⁻¹·g^k_j)``; the process model (smoothness)
acts on the deviation.

Rounds: round 0's reference is the longest demonstration resampled uniformly onto the ``T``
hidden steps (geodesic interpolation between neighbouring samples), each demonstration first
aligned to it by DTW (:func:`_initial_alignment`); after each round the reference
is re-centred on the nominal (``g_ref ← g_ref·exp(ẑ)``) and the next round starts from the
previous alignment, until the alignment stops changing or ``rounds`` are done.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .. import geometry as g
from .alignment import align_steps
from .learn import _EM, LearnedTrajectory, _check_length, _check_options, _fit, _Steps, hidden_length


@dataclass(frozen=True)
class PoseTrajectory:
    """A learned pose trajectory.

    Attributes:
        poses: ``T×4×4`` nominal poses ``g_ref(t)·exp(ẑ_t)``.
        reference: ``T×4×4`` the last round's reference ``g_ref``.
        fit: the :class:`~.learn.LearnedTrajectory` of the deviation in that reference's chart
            (its ``variance`` is the nominal's, in local coordinates at ``g_ref(t)``).
        rounds: how many rounds of re-centring ran.
    """

    poses: np.ndarray
    reference: np.ndarray
    fit: LearnedTrajectory
    rounds: int

    @property
    def alignment(self) -> list[np.ndarray]:
        """Per demonstration, the hidden index of each sample (strictly increasing, 0 … T − 1)."""
        return self.fit.alignment


def check_poses(demos: Sequence[np.ndarray]) -> list[np.ndarray]:
    """``demos`` as float64 ``N_k×4×4`` rigid transforms (``N_k ≥ 2``); :class:`ValueError` naming the bad one."""
    if isinstance(demos, np.ndarray):
        raise ValueError(f"demos must be a list of N×4×4 pose arrays, got one array of shape {demos.shape}; pass [array]")
    out = []
    for k, d in enumerate(demos):
        a = np.asarray(d)
        if a.ndim != 3 or a.shape[1:] != (4, 4) or a.dtype.kind not in "fiu" or not np.all(np.isfinite(a)) or len(a) < 2:
            raise ValueError(f"demonstration {k} must be N×4×4 finite poses with N ≥ 2, got {a.shape} {a.dtype}")
        R = a[:, :3, :3].astype(np.float64)
        if np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max() > 1e-6 or np.abs(a[:, 3] - [0, 0, 0, 1]).max() > 1e-9:
            raise ValueError(f"demonstration {k} must hold rigid transforms (orthonormal R, last row 0 0 0 1)")
        out.append(a.astype(np.float64))
    if not out:
        raise ValueError("need at least 1 demonstration, got 0")
    return out


def resample(poses: np.ndarray, T: int) -> np.ndarray:
    """``T`` poses evenly spaced in sample time along ``poses`` ``N×4×4``, each on the geodesic
    ``g_i·exp(a·log(g_i⁻¹·g_{i+1}))`` between its neighbouring samples."""
    s = np.linspace(0, len(poses) - 1, T)
    i = np.minimum(np.floor(s).astype(int), len(poses) - 2)
    a = (s - i)[:, None]
    step = g.se3_log(np.linalg.inv(poses[i]) @ poses[i + 1])
    return poses[i] @ g.se3_exp(a * step)


def chart(reference: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """``vee(log(g_ref(t)⁻¹·g_j))`` ``N×T×6`` of every sample ``g_j`` of ``poses`` at every hidden step ``t``."""
    inv_ref = np.linalg.inv(reference)
    return g.se3_log(inv_ref[None] @ poses[:, None])


class _ChartEM(_EM):
    """:class:`~.learn._EM` whose observations are the samples in the chart of their hidden step."""

    def __init__(self, charted: list[np.ndarray], times: list[np.ndarray], T: int, model, shared: bool):
        self.charted = charted
        super().__init__(self._observe(times), times, T, model, shared)

    def _observe(self, times: list[np.ndarray]) -> list[np.ndarray]:
        return [c[np.arange(len(c)), t] for c, t in zip(self.charted, times)]

    def set_times(self, times: list[np.ndarray]) -> None:
        self.ys = self._observe(times)
        self.y = np.concatenate(self.ys)
        super().set_times(times)

    def snapshot(self) -> tuple:
        return super().snapshot(), list(self.ys), self.y.copy()

    def restore(self, state: tuple) -> None:
        super().restore(state[0])
        self.ys, self.y = list(state[1]), state[2]


class _ChartSteps(_Steps):
    """:class:`~.learn._Steps` with the DTW cost of sample ``j`` at step ``t`` taken in ``t``'s chart."""

    def update(self, em: _ChartEM, sm) -> None:
        mean, var = sm.mean[:, :6], np.einsum("tii->ti", sm.cov[:, :6, :6])
        for k, c in enumerate(em.charted):
            cost = 0.5 * (((c - mean[None]) ** 2 + var[None]) @ (1 / em.R[k]))
            self.taus[k] = align_steps(cost, np.log(self.d[k]))
        self.d = np.stack([self._counts(t) for t in self.taus])
        em.set_times(self.taus)


def _initial_alignment(reference: np.ndarray, charted: list[np.ndarray]) -> list[np.ndarray]:
    """Each demonstration aligned to the reference by step-constrained DTW (equal step
    probabilities) on ``½(‖v‖²/L² + ‖ω‖²)``, ``L`` the reference's RMS distance from its mean
    position: a task with fast turns is too far from uniform time scaling for EM to recover."""
    p = reference[:, :3, 3]
    length2 = max(float(np.mean(np.sum((p - p.mean(0)) ** 2, 1))), 1e-12)
    weight = np.array([1 / length2] * 3 + [1.0] * 3)
    return [align_steps(0.5 * (c * c) @ weight, np.log(np.full(3, 1 / 3))) for c in charted]


def learn_poses(demos: Sequence[np.ndarray], *, rounds: int = 3, dynamics: str = "composition", iterations: int = 50,
                tol: float = 1e-5, observation_noise: str = "shared") -> PoseTrajectory:
    """Learns the nominal pose trajectory of ``demos`` (``N_k×4×4`` poses, each at its own speed).

    Args:
        demos: ``K ≥ 1`` pose trajectories, e.g. an object's ``wTo`` over each demonstration.
        rounds: at most this many re-centrings of the reference on the nominal (≥ 1).
        dynamics, iterations, tol, observation_noise: as :func:`.learn.learn`, per round; the noise
            is ``"shared"`` by default: with one Σ^(y)_k each, EM discounts a demonstration that
            the 1–3-step model cannot follow where it is much faster than the others (flip-box
            ground truth: 0.39 rad RMS on the fastest demonstration against 0.02 rad shared).

    Returns:
        The :class:`PoseTrajectory` of the last round.

    Raises:
        ValueError: a demonstration is not ``N×4×4`` finite rigid transforms, is too short or too
            long for ``T = round(2·mean N_k)``, or an option is invalid.
    """
    model = _check_options(dynamics, iterations, tol, observation_noise)
    if isinstance(rounds, bool) or not isinstance(rounds, (int, np.integer)) or rounds < 1:
        raise ValueError(f"rounds must be an int ≥ 1, got {rounds!r}")
    poses = check_poses(demos)
    T = hidden_length(poses)
    _check_length(poses, T)
    reference = resample(max(poses, key=len), T)
    charted = [chart(reference, p) for p in poses]
    taus = _initial_alignment(reference, charted)
    done = 0
    while True:
        done += 1
        if done > 1:
            charted = [chart(reference, p) for p in poses]
        em = _ChartEM(charted, taus, T, model, observation_noise == "shared")
        steps = _ChartSteps(taus)
        sm, history = _fit(em, iterations, tol, steps)
        fit = LearnedTrajectory(sm.mean[:, :6].copy(), np.einsum("tii->ti", sm.cov[:, :6, :6]).copy(), sm.mean[:, 6:].copy(),
                                np.array(history), em.R, em.Q, model.name, list(steps.taus), steps.d)
        nominal = reference @ g.se3_exp(fit.nominal)
        unchanged = done > 1 and all(np.array_equal(a, b) for a, b in zip(taus, steps.taus))
        if unchanged or done == rounds:
            return PoseTrajectory(nominal, reference, fit, done)
        reference, taus = nominal, list(steps.taus)
