"""Trajectory learning from several demonstrations (Coates, Abbeel & Ng, ICML 2008; seed 002 §VI).

The model (``shared/CONVENTIONS.md`` § seed 002 traps):

- a hidden trajectory of ``T = round(2·mean N_k)`` states ``x_t = [ξ_t; Δξ_t]`` (twist coordinates
  ``ξ = (v, ω)`` and their per-step increment) with ``x_{t+1} = f(x_t) + w``, ``w ~ N(0, Σ^(z))``
  and ``f`` one of :mod:`.dynamics` (``"composition"``, default, or seed 002 eq. 16 as printed);
- observations ``y^k_j = ξ_{τ^k_j} + e``, ``e ~ N(0, Σ^(y)_k)``;
- time indices ``τ^k_0 = 0``, ``τ^k_{N_k−1} = T − 1`` and ``τ^k_{j+1} − τ^k_j ∈ {1, 2, 3}`` with
  per-demonstration probabilities ``d^k``.

Σ^(y)_k is diagonal, per demonstration by default (seed 002's demonstrations are estimated from
different viewpoints) or one ``"shared"`` by all. Σ^(z) is white-noise acceleration per coordinate,
``q_i·[[1/3, 1/2], [1/2, 1]]`` on ``(ξ_i, Δξ_i)`` (:func:`white_acceleration_noise`).

Learning maximizes ``log p(y, τ | Σ^(z), Σ^(y), d)`` by coordinate ascent, as Coates et al. §3:

1. E-step — the extended RTS smoother (:mod:`.kalman`) of ``x`` given ``τ``, the dynamics
   linearized about the previous E-step's smoothed trajectory (iterated extended smoother);
   its innovations give ``log p(y | τ)``.
2. M-step, closed form (Shumway & Stoffer 1982): with ``S = mean_t E[w_t w_tᵀ]``,
   ``w_t = x_{t+1} − F_t x_t − b_t``, ``q_i = ½·tr(B⁻¹ S_(i))`` over the 2×2 block of coordinate ``i``;
   ``Σ^(y)_k = diag mean_j E[(y^k_j − ξ_{τ^k_j})(·)ᵀ]``. The ``q`` step is over-relaxed in log
   space (Salakhutdinov & Roweis 2003: doubled after each gain up to :data:`MAX_RELAXATION`, back
   to plain EM after a loss, which is undone).
3. Time indices — step-constrained DTW (:func:`.alignment.align_steps`) whose cost is the
   model's negative expected log-likelihood ``½ Σ_i [(y_i − ξ̂_{t,i})² + P_{t,ii}] / σ²_i − log d^k_step``,
   then ``d^k_s = (n_s + 1)/(N_k − 1 + 3)``, the step counts with one pseudo-count each (a
   Dirichlet(2, 2, 2) prior, so no step size becomes impossible after one iteration).

It stops when ``log p(y, τ)`` gains less than ``tol·|log p|`` over an iteration, when a plain
EM step loses, or after ``iterations`` E-steps; the best iterate is returned. Initialisation:
each demonstration scaled uniformly onto ``[0, T − 1]`` (``τ^k_j = round(j·(T − 1)/(N_k − 1))``),
``ξ̄`` the mean of the demonstrations interpolated at those times, ``Δξ̄`` its finite difference,
Σ^(y)_k a sixth of the variance of each demonstration's second difference (white noise's), ``q`` a power of ten times the variance
of ``ξ̄``'s second difference, the one of highest likelihood.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .alignment import align_steps
from .dynamics import Dynamics, dynamics as get_dynamics
from .kalman import Information, Smoothed, information, smooth
from .validate import check_demos

#: Variances never fall below this fraction of the data's variance per coordinate (keeps the
#: information-form update well conditioned when a demonstration is noise-free).
VARIANCE_FLOOR = 1e-10
#: The prior of ``x_0`` is ``N(x̄_0, PRIOR_SCALE·diag(data variance))``: weak but proper.
PRIOR_SCALE = 10.0
#: The shape ``B`` of each coordinate's process noise on ``(ξ_i, Δξ_i)``: white-noise acceleration
#: (Bar-Shalom, Li & Kirubarajan 2001 §6.2.2), ``Σ^(z) = q_i·B``. Full rank, one scale per
#: coordinate: a free diagonal Σ^(z) lets EM park the ξ-part near zero, where its update moves
#: a variance σ² by O(σ⁴) per iteration.
_WHITE_ACCELERATION = np.array([[1 / 3, 1 / 2], [1 / 2, 1.0]])
#: The search for ``q``'s starting scale begins at this fraction of the variance of ``ξ̄``'s second difference.
INITIAL_PROCESS_NOISE = 1e-2


def white_acceleration_noise(q: np.ndarray) -> np.ndarray:
    """Σ^(z) ``12×12`` from the per-coordinate scales ``q`` ``(6,)``: ``q_i·B`` on ``(ξ_i, Δξ_i)``."""
    Q = np.zeros((12, 12))
    i = np.arange(6)
    for a in range(2):
        for b in range(2):
            Q[i + 6 * a, i + 6 * b] = q * _WHITE_ACCELERATION[a, b]
    return Q
#: The over-relaxation of the M-step doubles after each gain, up to this.
MAX_RELAXATION = 16.0
NOISE_MODES = ("per_demonstration", "shared")


@dataclass(frozen=True)
class Fit:
    """The hidden trajectory of a fit.

    Attributes:
        nominal: ``T×6`` smoothed mean of ``ξ_t``.
        variance: ``T×6`` diagonal of the smoothed covariance of ``ξ_t``.
        increment: ``T×6`` smoothed mean of ``Δξ_t``.
        log_likelihood: ``log p(y, τ)`` after each E-step (``log p(y)`` for a known alignment).
        observation_noise: ``K×6`` diagonal of each ``Σ^(y)_k`` (equal rows when shared).
        process_noise: ``12×12`` Σ^(z) over ``[ξ; Δξ]`` (:func:`white_acceleration_noise`).
        dynamics: the process model's name.
    """

    nominal: np.ndarray
    variance: np.ndarray
    increment: np.ndarray
    log_likelihood: np.ndarray
    observation_noise: np.ndarray
    process_noise: np.ndarray
    dynamics: str


@dataclass(frozen=True)
class LearnedTrajectory(Fit):
    """A :class:`Fit` whose alignment was learned.

    Attributes:
        alignment: per demonstration, the hidden index of each observed sample (int, strictly
            increasing, from 0 to ``T − 1``).
        step_probabilities: ``K×3``, ``d^k`` of steps 1, 2, 3.
    """

    alignment: list[np.ndarray]
    step_probabilities: np.ndarray


def _check_options(dynamics: str, iterations: int, tol: float, observation_noise: str) -> Dynamics:
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
        raise ValueError(f"iterations must be an int ≥ 1, got {iterations!r}")
    if not np.isfinite(tol) or tol < 0:
        raise ValueError(f"tol must be a finite float ≥ 0, got {tol!r}")
    if observation_noise not in NOISE_MODES:
        raise ValueError(f"observation_noise must be one of {NOISE_MODES}, got {observation_noise!r}")
    return get_dynamics(dynamics)


def hidden_length(demos: Sequence[np.ndarray]) -> int:
    """``T = round(2·mean N_k)``, the hidden trajectory's length (Coates et al. §3)."""
    return int(round(2 * np.mean([len(d) for d in demos])))


class _EM:
    """The parameters and observations of one fit; :meth:`e_step` and :meth:`m_step` update them."""

    def __init__(self, ys: list[np.ndarray], times: list[np.ndarray], T: int, model: Dynamics, shared: bool):
        self.ys, self.T, self.model, self.shared = ys, T, model, shared
        self.y = np.concatenate(ys)
        self.owner = np.concatenate([np.full(len(y), k) for k, y in enumerate(ys)])
        scale = np.var(self.y, 0) + np.finfo(float).tiny
        self.set_times(times)
        x_ref = np.empty((T, 12))
        grid = np.arange(T, dtype=float)
        x_ref[:, :6] = np.mean([np.stack([np.interp(grid, tk, y[:, c]) for c in range(6)], 1) for tk, y in zip(times, ys)], 0)
        x_ref[:, 6:] = np.gradient(x_ref[:, :6], axis=0)
        self.x_ref = x_ref
        self.floor = VARIANCE_FLOOR * np.concatenate([scale, np.var(x_ref[:, 6:], 0) + np.finfo(float).tiny])
        self.mu0 = x_ref[0].copy()
        self.P0 = np.diag(PRIOR_SCALE * np.concatenate([scale, np.var(x_ref[:, 6:], 0)]) + self.floor)
        # white noise of variance σ² gives its second difference 6σ²; the motion adds a little
        self.R = self._pool(np.concatenate([np.repeat(np.var(np.diff(y, 2, axis=0), 0, keepdims=True) / 6, len(y), 0) for y in ys]))
        self.q = np.maximum(np.var(np.diff(x_ref[:, :6], 2, axis=0), 0), self.floor[6:])
        self._scale_process_noise()

    def _scale_process_noise(self) -> None:
        """Scales ``q`` by the power of 10 (from :data:`INITIAL_PROCESS_NOISE` up or down) of highest
        likelihood: the variance of ``ξ̄``'s second difference is mostly observation noise, and the
        right ``q`` falls with ``T`` (its acceleration per step does), too far for EM to walk quickly."""
        base = self.q.copy()

        def ll(scale: float) -> float:
            self.q = np.maximum(scale * base, self.floor[6:])
            return self.e_step()[0].log_likelihood

        scale, best = INITIAL_PROCESS_NOISE, ll(INITIAL_PROCESS_NOISE)
        for factor in (0.1, 10.0):
            while True:
                trial = ll(scale * factor)
                if trial <= best:
                    break
                scale, best = scale * factor, trial
        self.q = np.maximum(scale * base, self.floor[6:])

    def set_times(self, times: list[np.ndarray]) -> None:
        t = np.concatenate(times).astype(float)
        self.index = np.minimum(np.floor(t).astype(np.int64), self.T - 1)
        self.offset = t - self.index

    def _pool(self, sq: np.ndarray) -> np.ndarray:
        """``K×6`` variances: the mean of ``sq`` ``(n, 6)`` per demonstration, or over all when shared."""
        K = len(self.ys)
        if self.shared:
            per = np.tile(sq.mean(0), (K, 1))
        else:
            per = np.stack([np.bincount(self.owner, sq[:, c], K) for c in range(6)], 1) / np.bincount(self.owner, minlength=K)[:, None]
        return np.maximum(per, self.floor[:6])

    def e_step(self) -> tuple[Smoothed, np.ndarray, np.ndarray]:
        F, b = self.model.linearize(self.x_ref[:-1])
        obs: Information = information(self.T, self.index, self.offset, self.y, 1 / self.R[self.owner])
        return smooth(F, b, self.Q, self.mu0, self.P0, obs), F, b

    @property
    def Q(self) -> np.ndarray:
        """Σ^(z) ``12×12``: ``q_i·B`` on ``(ξ_i, Δξ_i)``."""
        return white_acceleration_noise(self.q)

    def snapshot(self) -> tuple:
        return self.q.copy(), self.R.copy(), self.x_ref.copy(), self.index.copy(), self.offset.copy()

    def restore(self, state: tuple) -> None:
        self.q, self.R, self.x_ref, self.index, self.offset = state

    def m_step(self, sm: Smoothed, F: np.ndarray, b: np.ndarray, relax: float) -> None:
        """The closed-form updates of Σ^(y) and of ``q``, the latter taken ``relax`` times as far in
        log-variance (adaptive over-relaxed EM; ``relax = 1`` is plain EM)."""
        x, P = sm.mean, sm.cov
        e = x[1:] - np.einsum("tij,tj->ti", F, x[:-1]) - b
        FC = F @ np.swapaxes(sm.cross, 1, 2)  # F·Cᵀ, C = Cov(x_{t+1}, x_t)
        S = np.mean(e[:, :, None] * e[:, None, :] + P[1:] - FC - np.swapaxes(FC, 1, 2) + F @ P[:-1] @ np.swapaxes(F, 1, 2), 0)
        i = np.arange(6)
        block = np.stack([[S[i, i], S[i, i + 6]], [S[i + 6, i], S[i + 6, i + 6]]])  # (2, 2, 6)
        q = np.maximum(np.einsum("ab,bai->i", np.linalg.inv(_WHITE_ACCELERATION), block) / 2, self.floor[6:])
        a = self.offset[:, None]
        Pi = P[self.index]
        pred = x[self.index, :6] + a * x[self.index, 6:]
        var = np.einsum("nii->ni", Pi[:, :6, :6]) + 2 * a * np.einsum("nii->ni", Pi[:, :6, 6:]) + a * a * np.einsum("nii->ni", Pi[:, 6:, 6:])
        R = self._pool((self.y - pred) ** 2 + var)
        self.q = np.maximum(self.q * (q / self.q) ** relax, self.floor[6:])
        self.R = R
        self.x_ref = x


def _fit(em: _EM, iterations: int, tol: float, realign: _Fixed | _Steps) -> tuple[Smoothed, list[float]]:
    """Alternates E-step, over-relaxed M-step and ``realign.update`` until ``log p`` stalls.

    Leaves ``em`` and ``realign`` at the best iterate; returns its posterior and the history of
    ``log p`` over the accepted iterates.
    """
    sm, F, b = em.e_step()
    ll = sm.log_likelihood + realign.log_prior()
    history = [ll]
    relax = 1.0
    for _ in range(iterations - 1):
        saved = em.snapshot(), realign.snapshot()
        em.m_step(sm, F, b, relax)
        realign.update(em, sm)
        new_sm, new_F, new_b = em.e_step()
        new_ll = new_sm.log_likelihood + realign.log_prior()
        if new_ll >= ll:
            gain, relax = new_ll - ll, min(2 * relax, MAX_RELAXATION)
            sm, F, b, ll = new_sm, new_F, new_b, new_ll
            history.append(ll)
            if gain <= tol * abs(ll):
                break
            continue
        em.restore(saved[0])
        realign.restore(saved[1])
        if relax == 1.0:  # a plain EM step lost: nothing left to gain
            break
        relax = 1.0
    return sm, history


class _Fixed:
    """A known alignment: no prior over time indices, nothing to update."""

    @staticmethod
    def log_prior() -> float:
        return 0.0

    @staticmethod
    def snapshot() -> None:
        return None

    @staticmethod
    def restore(state: None) -> None:
        return None

    @staticmethod
    def update(em: _EM, sm: Smoothed) -> None:
        return None


class _Steps:
    """The learned alignment: step-constrained DTW and the step probabilities ``d^k``."""

    def __init__(self, taus: list[np.ndarray]):
        self.taus = taus
        self.d = np.stack([self._counts(t) for t in taus])

    @staticmethod
    def _counts(tau: np.ndarray) -> np.ndarray:
        n = np.bincount(np.diff(tau) - 1, minlength=3)
        return (n + 1) / (len(tau) - 1 + 3)

    def log_prior(self) -> float:
        """``log p(τ | d) = Σ_k Σ_j log d^k_{τ_{j+1} − τ_j}``."""
        return sum(float(np.sum(np.log(d[np.diff(t) - 1]))) for t, d in zip(self.taus, self.d))

    def snapshot(self) -> tuple:
        return list(self.taus), self.d.copy()

    def restore(self, state: tuple) -> None:
        self.taus, self.d = list(state[0]), state[1]

    def update(self, em: _EM, sm: Smoothed) -> None:
        mean, var = sm.mean[:, :6], np.einsum("tii->ti", sm.cov[:, :6, :6])
        for k, y in enumerate(em.ys):
            r_inv = 1 / em.R[k]
            # ½ Σ_i r_i⁻¹ [(y_i − m_ti)² + P_t,ii], expanded so it is two matrix products
            cost = 0.5 * (((y * y) @ r_inv)[:, None] - 2 * (y * r_inv) @ mean.T + ((mean * mean + var) @ r_inv)[None, :])
            self.taus[k] = align_steps(cost, np.log(self.d[k]))
        self.d = np.stack([self._counts(t) for t in self.taus])
        em.set_times(self.taus)


def _check_length(ys: list[np.ndarray], T: int) -> None:
    for k, y in enumerate(ys):
        n = len(y)
        if 3 * (n - 1) < T - 1:
            raise ValueError(f"demonstration {k} has {n} samples, too short for T = {T} hidden steps (2·mean N_k) "
                             f"advancing at most 3 per sample: needs ≥ {(T - 1 + 2) // 3 + 1}")
        if n > T:
            raise ValueError(f"demonstration {k} has {n} samples, more than T = {T} hidden steps (2·mean N_k) "
                             "advancing at least 1 per sample")


def learn(demos: Sequence[np.ndarray], *, dynamics: str = "composition", iterations: int = 50, tol: float = 1e-5,
          observation_noise: str = "per_demonstration") -> LearnedTrajectory:
    """Learns the nominal trajectory, its variance and each demonstration's time alignment.

    Args:
        demos: ``K ≥ 1`` arrays ``N_k×6`` of twist coordinates ``ξ = (v, ω)``, each at its own speed.
        dynamics: ``"composition"`` (``ξ + J_l(ξ)⁻¹·Δξ``) or ``"eq16"`` (seed 002 eq. 16 as printed).
        iterations: at most this many E-steps.
        tol: stop when an iteration gains less than ``tol·|log p(y, τ)|``.
        observation_noise: ``"per_demonstration"`` (one Σ^(y)_k each) or ``"shared"``.

    Returns:
        The :class:`LearnedTrajectory` of the iterate with the highest ``log p(y, τ)``.

    Raises:
        ValueError: a demonstration is not ``N×6`` finite numbers, none is given, one is too short
            (``3·(N_k − 1) < T − 1``) or too long (``N_k > T``) for ``T``, or an option is invalid.
    """
    model = _check_options(dynamics, iterations, tol, observation_noise)
    ys = check_demos(demos)
    T = hidden_length(ys)
    _check_length(ys, T)
    taus = [np.round(np.arange(len(y)) * (T - 1) / (len(y) - 1)).astype(np.int64) for y in ys]
    em = _EM(ys, taus, T, model, observation_noise == "shared")
    steps = _Steps(taus)
    sm, history = _fit(em, iterations, tol, steps)
    return LearnedTrajectory(sm.mean[:, :6].copy(), np.einsum("tii->ti", sm.cov[:, :6, :6]).copy(), sm.mean[:, 6:].copy(),
                             np.array(history), em.R, em.Q, model.name, list(steps.taus), steps.d)


def fit_aligned(demos: Sequence[np.ndarray], hidden_times: Sequence[np.ndarray], T: int, *, dynamics: str = "composition",
                iterations: int = 50, tol: float = 1e-5, observation_noise: str = "per_demonstration") -> Fit:
    """The same model with a known alignment: EM of Σ^(z), Σ^(y) and smoothing only, no DTW.

    ``hidden_times[k]`` ``(N_k,)`` are the (fractional, non-decreasing) hidden times in
    ``[0, T − 1]`` of demonstration ``k``'s samples; a sample at ``t + a`` observes
    ``ξ_t + a·Δξ_t``. With the true times of synthetic data this is the noise-limited reference
    of :func:`learn`: what the model recovers when the alignment is not in doubt.
    """
    model = _check_options(dynamics, iterations, tol, observation_noise)
    ys = check_demos(demos)
    times = [np.asarray(t, dtype=float) for t in hidden_times]
    if len(times) != len(ys):
        raise ValueError(f"need one hidden_times array per demonstration ({len(ys)}), got {len(times)}")
    for k, (t, y) in enumerate(zip(times, ys)):
        if t.shape != (len(y),) or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0) or t[0] < 0 or t[-1] > T - 1:
            raise ValueError(f"hidden_times[{k}] must be {len(y)} non-decreasing floats in [0, {T - 1}], got shape {t.shape}")
    em = _EM(ys, times, T, model, observation_noise == "shared")
    sm, history = _fit(em, iterations, tol, _Fixed())
    return Fit(sm.mean[:, :6].copy(), np.einsum("tii->ti", sm.cov[:, :6, :6]).copy(), sm.mean[:, 6:].copy(),
               np.array(history), em.R, em.Q, model.name)
