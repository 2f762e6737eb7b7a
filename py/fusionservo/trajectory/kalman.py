"""Kalman filter and Rauch–Tung–Striebel smoother for ``x_{t+1} = F_t·x_t + b_t + w``, ``w ~ N(0, Q)``,
with any number of observations of ``ξ`` per step (Coates, Abbeel & Ng 2008 §3, the E-step).

An observation ``y = H·x + e``, ``e ~ N(0, diag(r))``, has ``H = [I, a·I]`` (``a = 0``: ``y`` sees
``ξ_t``; ``0 < a < 1``: a sample between steps ``t`` and ``t + 1`` at fractional time ``t + a``, to
first order ``ξ_{t+a} ≈ ξ_t + a·Δξ_t``). The update is done in information form, which folds the
``0…K`` observations of a step into ``J_t = Σ Hᵀ R⁻¹ H`` and ``h_t = Σ Hᵀ R⁻¹ y`` (built at once by
:func:`information`). The filter is the only sequential loop (two 12×12 inverses per step); the
smoother gains, cross-covariances and the log-likelihood are batched afterwards. Hand-written
because filterpy and pykalman take one observation vector per step, not a variable number.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LOG_2PI = float(np.log(2 * np.pi))


@dataclass(frozen=True)
class Information:
    """The observations of each of ``T`` steps in information form.

    ``J`` ``(T, 12, 12)``, ``h`` ``(T, 12)``, ``quad`` ``(T,)`` = ``Σ yᵀR⁻¹y``, ``norm`` ``(T,)`` =
    ``Σ (½·log|R⁻¹| − 3·log 2π)`` over the step's observations.
    """

    J: np.ndarray
    h: np.ndarray
    quad: np.ndarray
    norm: np.ndarray


def information(T: int, index: np.ndarray, offset: np.ndarray, y: np.ndarray, r_inv: np.ndarray) -> Information:
    """Folds observations ``y`` ``(n, 6)`` at steps ``index`` ``(n,)`` (ints in ``[0, T)``) with
    fractional ``offset`` ``(n,)`` and inverse noise variances ``r_inv`` ``(n, 6)`` into :class:`Information`."""
    a = offset[:, None]
    J = np.zeros((T, 12, 12))
    d = np.arange(6)
    for rows, cols, weight in ((d, d, r_inv), (d, d + 6, a * r_inv), (d + 6, d, a * r_inv), (d + 6, d + 6, a * a * r_inv)):
        np.add.at(J, (index[:, None], rows, cols), weight)
    h = np.zeros((T, 12))
    np.add.at(h, (index[:, None], d), r_inv * y)
    np.add.at(h, (index[:, None], d + 6), a * r_inv * y)
    quad = np.bincount(index, np.sum(r_inv * y * y, 1), T)
    norm = np.bincount(index, 0.5 * np.sum(np.log(r_inv), 1) - 3 * LOG_2PI, T)
    return Information(J, h, quad, norm)


@dataclass(frozen=True)
class Smoothed:
    """Posterior of the hidden states given all observations.

    ``mean`` ``(T, 12)``, ``cov`` ``(T, 12, 12)``, ``cross`` ``(T − 1, 12, 12)`` = ``Cov(x_{t+1}, x_t)``,
    ``log_likelihood`` = ``log p(y | Q, R)`` of the (linearized) model.
    """

    mean: np.ndarray
    cov: np.ndarray
    cross: np.ndarray
    log_likelihood: float


def smooth(F: np.ndarray, b: np.ndarray, Q: np.ndarray, mu0: np.ndarray, P0: np.ndarray, obs: Information) -> Smoothed:
    """RTS smoothing of ``T`` steps: ``F`` ``(T − 1, 12, 12)``, ``b`` ``(T − 1, 12)``, ``Q`` ``(12, 12)``,
    prior ``x_0 ~ N(mu0, P0)``.

    ``log p(y_t | y_{<t}) = −½(quad_t + mᵀP⁻¹m − ηᵀΛ⁻¹η) − ½ log|P| − ½ log|Λ| + norm_t`` with the
    prediction ``N(m, P)``, ``Λ = P⁻¹ + J_t`` and ``η = P⁻¹m + h_t`` (the Gaussian integral of
    prediction × observations).
    """
    T = obs.J.shape[0]
    m_pred = np.empty((T, 12))
    P_pred = np.empty((T, 12, 12))
    P_pred_inv = np.empty((T, 12, 12))
    x_f = np.empty((T, 12))
    P_f = np.empty((T, 12, 12))
    m, P = mu0, P0
    inv = np.linalg.inv
    J, h = obs.J, obs.h
    for t in range(T):
        m_pred[t], P_pred[t] = m, P
        P_inv = P_pred_inv[t] = inv(P)
        P_t = P_f[t] = inv(P_inv + J[t])
        x = x_f[t] = P_t @ (P_inv @ m + h[t])
        if t < T - 1:  # predict step t + 1
            Ft = F[t]
            m = Ft @ x + b[t]
            P = Ft @ P_t @ Ft.T + Q
    p_m = (P_pred_inv @ m_pred[:, :, None])[:, :, 0]
    eta = p_m + obs.h
    quad = obs.quad + np.sum(m_pred * p_m, 1) - np.sum(eta * x_f, 1)
    logdet = np.linalg.slogdet(P_pred)[1] - np.linalg.slogdet(P_f)[1]  # log|P| + log|Λ|, |Λ| = 1/|P_f|
    log_likelihood = float(np.sum(-0.5 * quad - 0.5 * logdet + obs.norm))
    # RTS gains G_t = P_f,t F_tᵀ P_pred,t+1⁻¹, batched; the recursion itself is sequential.
    G = P_f[:-1] @ np.swapaxes(F, 1, 2) @ P_pred_inv[1:]
    x_s = x_f.copy()
    P_s = P_f.copy()
    for t in range(T - 2, -1, -1):
        x_s[t] += G[t] @ (x_s[t + 1] - m_pred[t + 1])
        P_s[t] += G[t] @ (P_s[t + 1] - P_pred[t + 1]) @ G[t].T
    cross = P_s[1:] @ np.swapaxes(G, 1, 2)
    return Smoothed(x_s, P_s, cross, log_likelihood)
