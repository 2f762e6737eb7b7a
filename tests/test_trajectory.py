"""fusionservo.trajectory (seed 002 §VI; Coates, Abbeel & Ng 2008) against brute force, finite
differences, the SE(3) exponential, the paper's eq. 16 and synthetic demonstrations whose true
trajectory and time warps are known."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import multivariate_normal

from fusionservo import geometry as g
from fusionservo import trajectory as tr
from fusionservo.trajectory import synthetic as syn
from fusionservo.trajectory.alignment import align_steps, dtw_path
from fusionservo.trajectory.dynamics import DYNAMICS
from fusionservo.trajectory.kalman import information, smooth
from fusionservo.trajectory.lie import left_jacobian_inverse

NOISE = [0.01] * 3 + [0.02] * 3


def twist(rng: np.random.Generator, angle: float) -> np.ndarray:
    xi = np.concatenate([rng.normal(size=3) * 0.3, rng.normal(size=3)])
    xi[3:] *= angle / np.linalg.norm(xi[3:])
    return xi


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(1e-5, 2.5))
def test_composition_is_the_first_order_of_exp_composition(seed, angle):
    """``ξ + J_l(ξ)⁻¹·Δξ`` matches ``vee(log(exp(Δξ)·exp(ξ)))`` to O(‖Δξ‖²): halving Δξ quarters the error."""
    rng = np.random.default_rng(seed)
    xi, direction = twist(rng, angle), rng.normal(size=6)
    errors = []
    for size in (2e-3, 1e-3):
        d = direction * size / np.linalg.norm(direction)
        exact = g.se3_log(g.se3_exp(d) @ g.se3_exp(xi))
        state = np.concatenate([xi, d])
        errors.append(np.linalg.norm(DYNAMICS["composition"].step(state)[:6] - exact))
    assert errors[1] < 0.3 * errors[0] + 1e-12
    assert errors[0] < 50 * 2e-3**2


def test_composition_and_eq16_differ_as_conventions_say():
    """‖ω‖ ≈ 0.5 rad, ‖Δξ‖ ≈ 0.01: eq. 16's step is not the composition's (CONVENTIONS, seed 002 traps)."""
    rng = np.random.default_rng(3)
    xi, d = twist(rng, 0.5), rng.normal(size=6)
    d *= 0.01 / np.linalg.norm(d)
    state = np.concatenate([xi, d])
    comp = DYNAMICS["composition"].step(state)[:6] - xi
    eq16 = DYNAMICS["eq16"].step(state)[:6] - xi
    exact = g.se3_log(g.se3_exp(d) @ g.se3_exp(xi)) - xi
    assert np.linalg.norm(comp - exact) < 1e-2 * np.linalg.norm(exact)
    assert np.linalg.norm(eq16 - exact) > 0.5 * np.linalg.norm(exact)


def test_eq16_is_the_printed_formula():
    """Seed 002 eq. 16 with eq. 15's ``A = [[−ω̂, −v̂], [0, −ω̂]]``, by hand: ξ = (1, 2, 3, 0.1, 0.2, 0.3),
    Δξ = (0.01, 0, 0, 0, 0.02, 0): −ω×Δv − v×Δω = (0.06, −0.003, −0.018), −ω×Δω = (0.006, 0, −0.002)."""
    state = np.array([1, 2, 3, 0.1, 0.2, 0.3, 0.01, 0, 0, 0, 0.02, 0])
    expected = np.array([1.06, 1.997, 2.982, 0.106, 0.2, 0.298, 0.01, 0, 0, 0, 0.02, 0])
    np.testing.assert_allclose(DYNAMICS["eq16"].step(state), expected, atol=1e-15)


@pytest.mark.parametrize("name", sorted(DYNAMICS))
def test_jacobian_matches_central_differences(name):
    rng = np.random.default_rng(4)
    x = np.concatenate([rng.normal(size=(5, 6)), 0.05 * rng.normal(size=(5, 6))], 1)
    model, h = DYNAMICS[name], 1e-6
    numeric = np.stack([(model.step(x + h * e) - model.step(x - h * e)) / (2 * h) for e in np.eye(12)], -1)
    np.testing.assert_allclose(model.jacobian(x).real, numeric, atol=1e-8)


def test_left_jacobian_inverse_small_angle_series_is_continuous():
    rng = np.random.default_rng(5)
    xi = twist(rng, 1.0)
    below, above = xi.copy(), xi.copy()
    below[3:] *= 0.999e-3
    above[3:] *= 1.001e-3
    np.testing.assert_allclose(left_jacobian_inverse(below), left_jacobian_inverse(above), atol=1e-5)


def test_smoother_equals_the_joint_gaussian_posterior():
    """Means, covariances, lag-one cross-covariances and log p(y) against conditioning the joint
    Gaussian of all states and observations (scipy), with repeated and fractional observation times."""
    rng = np.random.default_rng(0)
    T = 6
    F = np.tile(np.block([[np.eye(6), np.eye(6)], [np.zeros((6, 6)), np.eye(6)]]), (T - 1, 1, 1))
    F[:, :6, :6] += 0.01 * rng.normal(size=(T - 1, 6, 6))
    b = 0.1 * rng.normal(size=(T - 1, 12))
    Q, P0, mu0 = np.diag(rng.uniform(0.1, 1, 12)), np.diag(rng.uniform(1, 2, 12)), rng.normal(size=12)
    index, offset = np.array([0, 1, 1, 3, 5, 5, 2]), np.array([0, 0, 0.3, 0, 0, 0.7, 0])
    y, r_inv = rng.normal(size=(7, 6)), rng.uniform(1, 3, (7, 6))
    s = smooth(F, b, Q, mu0, P0, information(T, index, offset, y, r_inv))
    n = 12 * T
    mean, C = np.zeros(n), np.zeros((n, n))
    mean[:12], C[:12, :12] = mu0, P0
    for t in range(1, T):
        cur, prev = slice(12 * t, 12 * t + 12), slice(12 * t - 12, 12 * t)
        mean[cur] = F[t - 1] @ mean[prev] + b[t - 1]
        C[cur, : 12 * t] = F[t - 1] @ C[prev, : 12 * t]
        C[: 12 * t, cur] = C[cur, : 12 * t].T
        C[cur, cur] = F[t - 1] @ C[prev, prev] @ F[t - 1].T + Q
    H, R = np.zeros((42, n)), np.zeros((42, 42))
    for i, (t, a) in enumerate(zip(index, offset)):
        H[6 * i:6 * i + 6, 12 * t:12 * t + 6] = np.eye(6)
        H[6 * i:6 * i + 6, 12 * t + 6:12 * t + 12] = a * np.eye(6)
        R[6 * i:6 * i + 6, 6 * i:6 * i + 6] = np.diag(1 / r_inv[i])
    S = H @ C @ H.T + R
    gain = C @ H.T @ np.linalg.inv(S)
    post_mean, post_cov = mean + gain @ (y.ravel() - H @ mean), C - gain @ H @ C
    assert s.log_likelihood == pytest.approx(multivariate_normal(H @ mean, S).logpdf(y.ravel()), abs=1e-9)
    np.testing.assert_allclose(s.mean, post_mean.reshape(T, 12), atol=1e-10)
    np.testing.assert_allclose(s.cov, [post_cov[12 * t:12 * t + 12, 12 * t:12 * t + 12] for t in range(T)], atol=1e-10)
    np.testing.assert_allclose(s.cross, [post_cov[12 * t + 12:12 * t + 24, 12 * t:12 * t + 12] for t in range(T - 1)], atol=1e-10)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 6))
def test_step_alignment_is_the_brute_force_optimum(seed, N):
    rng = np.random.default_rng(seed)
    T = int(rng.integers(N, 3 * N - 1))
    cost, log_d = rng.uniform(size=(N, T)), np.log(rng.dirichlet([1, 1, 1]))

    def total(tau):
        return cost[np.arange(N), tau].sum() - log_d[np.diff(tau) - 1].sum()

    best = min(total(np.concatenate([[0], np.cumsum(s)])) for s in itertools.product((1, 2, 3), repeat=N - 1) if sum(s) == T - 1)
    tau = align_steps(cost, log_d)
    assert tau[0] == 0 and tau[-1] == T - 1 and set(np.diff(tau)) <= {1, 2, 3}
    assert total(tau) == pytest.approx(best, abs=1e-12)


def test_step_alignment_refuses_an_impossible_span():
    with pytest.raises(ValueError, match="4 samples cannot span 11 hidden steps"):
        align_steps(np.zeros((4, 11)), np.log(np.full(3, 1 / 3)))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 7), st.integers(1, 7))
def test_dtw_path_is_the_textbook_optimum(seed, N, M):
    cost = np.random.default_rng(seed).uniform(size=(N, M))
    D = np.full((N + 1, M + 1), np.inf)
    D[0, 0] = 0
    for i, j in itertools.product(range(1, N + 1), range(1, M + 1)):
        D[i, j] = cost[i - 1, j - 1] + min(D[i - 1, j - 1], D[i - 1, j], D[i, j - 1])
    i, j = dtw_path(cost)
    assert (i[0], j[0], i[-1], j[-1]) == (0, 0, N - 1, M - 1)
    assert set(zip(np.diff(i), np.diff(j))) <= {(1, 0), (0, 1), (1, 1)}
    assert cost[i, j].sum() == pytest.approx(D[N, M], abs=1e-12)


def _recovery(seed: int):
    rng = np.random.default_rng(seed)
    data = syn.warped_demonstrations(rng, int(rng.integers(3, 6)), 100, NOISE, dwell=(1, 2))
    T = tr.hidden_length(data.demos)
    result = tr.learn(data.demos)
    # Noise-limited reference: the same model and EM with the TRUE alignment (hidden time (T − 1)·s).
    oracle = tr.fit_aligned(data.demos, [s * (T - 1) for s in data.true_times], T)
    return data, T, result, oracle


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_learning_recovers_a_known_trajectory(seed):
    """3–5 demonstrations at 0.7–1.4× with a wobble and a 1–2-sample dwell, noise σ = (0.01 ×3, 0.02 ×3)."""
    data, T, result, oracle = _recovery(seed)
    oracle_rms = float(np.sqrt(np.mean((oracle.nominal - syn.truth(np.arange(T) / (T - 1))) ** 2)))
    rms = syn.nominal_rms(result.nominal, result.alignment, data.true_times)
    assert rms <= 1.5 * oracle_rms
    assert syn.path_rms(result.nominal) <= 1.5 * syn.path_rms(oracle.nominal)
    for tau, y in zip(result.alignment, data.demos):
        assert tau.shape == (len(y),) and tau[0] == 0 and tau[-1] == T - 1 and np.all(np.diff(tau) >= 1)
    errors = syn.alignment_errors(result.alignment, data.true_times, T)
    assert max(e.max() for e in errors) <= 2.0
    baseline = tr.dtw_average(data.demos)
    assert rms < float(np.sqrt(np.mean((baseline - syn.truth(data.true_times[0])) ** 2)))
    assert syn.path_rms(result.nominal) < syn.path_rms(baseline)
    np.testing.assert_allclose(np.sqrt(result.observation_noise), np.tile(NOISE, (len(data.demos), 1)), rtol=0.3)
    assert np.all(np.diff(result.log_likelihood) >= 0)
    np.testing.assert_allclose(result.step_probabilities.sum(1), 1)


def test_composition_learns_the_path_better_than_eq16():
    data = syn.warped_demonstrations(np.random.default_rng(0), 3, 100, NOISE, dwell=(1, 2))
    comp, eq16 = (tr.learn(data.demos, dynamics=name) for name in ("composition", "eq16"))
    assert eq16.dynamics == "eq16" and np.all(np.isfinite(eq16.nominal))
    assert syn.path_rms(comp.nominal) < syn.path_rms(eq16.nominal)


def test_learning_is_deterministic_and_shares_noise_on_request():
    data = syn.warped_demonstrations(np.random.default_rng(7), 3, 60, NOISE)
    a, b = tr.learn(data.demos), tr.learn(data.demos)
    for field in ("nominal", "variance", "log_likelihood", "observation_noise", "process_noise", "step_probabilities"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    for x, y in zip(a.alignment, b.alignment):
        np.testing.assert_array_equal(x, y)
    shared = tr.learn(data.demos, observation_noise="shared")
    assert np.all(shared.observation_noise == shared.observation_noise[0])
    assert shared.nominal.shape == (tr.hidden_length(data.demos), 6) and shared.variance.min() > 0


def test_one_demonstration_is_smoothed_onto_twice_its_length():
    data = syn.warped_demonstrations(np.random.default_rng(8), 1, 80, NOISE)
    result = tr.learn(data.demos)
    assert result.nominal.shape == (2 * len(data.demos[0]), 6)
    assert syn.path_rms(result.nominal) < 0.9 * syn.path_rms(data.demos[0])  # smoothing removes noise


def _demos(*shapes):
    return [np.zeros(s) for s in shapes]


@pytest.mark.parametrize("demos, kwargs, message", [
    ([np.zeros((40, 6)), np.zeros((40, 6)), np.zeros((40, 5))], {}, r"demonstration 2 must be N×6 finite floats, got \(40, 5\)"),
    ([], {}, "at least 1 demonstration, got 0"),
    (np.zeros((40, 6)), {}, "list of N×6 arrays, got one array"),
    ([np.zeros((40, 6)), np.full((40, 6), np.nan)], {}, "demonstration 1 must be N×6 finite floats"),
    ([np.zeros((40, 6)), np.zeros((40, 6), bool)], {}, "demonstration 1 must be N×6 finite floats"),
    ([np.zeros((1, 6))], {}, "demonstration 0 must have at least 2 samples"),
    (_demos((100, 6), (100, 6), (20, 6)), {}, r"demonstration 2 has 20 samples, too short for T = 147"),
    (_demos((30, 6), (30, 6), (30, 6), (30, 6), (90, 6)), {}, r"demonstration 4 has 90 samples, more than T = 84"),
    (_demos((40, 6), (40, 6)), {"dynamics": "adjoint"}, "dynamics must be one of"),
    (_demos((40, 6), (40, 6)), {"iterations": 0}, "iterations must be an int ≥ 1"),
    (_demos((40, 6), (40, 6)), {"tol": -1.0}, "tol must be a finite float ≥ 0"),
    (_demos((40, 6), (40, 6)), {"observation_noise": "one"}, "observation_noise must be one of"),
])
def test_bad_input_raises_a_clear_error(demos, kwargs, message):
    with pytest.raises(ValueError, match=message):
        tr.learn(demos, **kwargs)


def test_fit_aligned_and_baseline_check_their_input():
    demos = _demos((40, 6), (40, 6))
    with pytest.raises(ValueError, match=r"hidden_times\[1\] must be 40 non-decreasing floats in \[0, 79\]"):
        tr.fit_aligned(demos, [np.linspace(0, 79, 40), np.linspace(79, 0, 40)], 80)
    with pytest.raises(ValueError, match="one hidden_times array per demonstration"):
        tr.fit_aligned(demos, [np.linspace(0, 79, 40)], 80)
    with pytest.raises(ValueError, match="reference must index one of the 2"):
        tr.dtw_average(demos, reference=2)


def test_baseline_of_identical_demonstrations_is_the_demonstration():
    y = syn.truth(np.linspace(0, 1, 50))
    np.testing.assert_allclose(tr.dtw_average([y, y[::2], y]), y, atol=0.05)
    np.testing.assert_array_equal(tr.dtw_average([y, y]), y)


def test_plot_writes_a_png(tmp_path):
    data = syn.warped_demonstrations(np.random.default_rng(9), 3, 40, NOISE)
    path = tr.plot_learned(data.demos, tr.learn(data.demos, iterations=3), tmp_path / "fig5.png", "synthetic")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _rolling_pose(s: np.ndarray) -> np.ndarray:
    """A box rolled through 2π about x while it moves 0.2 m along x and lifts 0.1 m (s ∈ [0, 1])."""
    pose = np.zeros(s.shape + (6,))
    pose[..., 0], pose[..., 2], pose[..., 3] = 0.2 * s, 0.1 * np.sin(np.pi * s), 2 * np.pi * s
    return g.pose_to_matrix(pose)


def test_learn_poses_recovers_a_full_turn():
    rng = np.random.default_rng(3)
    data = syn.warped_demonstrations(rng, 3, 80, [0.0] * 6, dwell=(1, 2))
    noise = [g.se3_exp(rng.normal(0, [0.002] * 3 + [0.01] * 3, (len(s), 6))) for s in data.true_times]
    demos = [_rolling_pose(s) @ e for s, e in zip(data.true_times, noise)]
    result = tr.learn_poses(demos)
    assert result.poses.shape == (tr.hidden_length(demos), 4, 4)
    for tau, s in zip(result.alignment, data.true_times):
        truth = _rolling_pose(s)
        angle = np.linalg.norm(g.so3_log(np.swapaxes(result.poses[tau][:, :3, :3], 1, 2) @ truth[:, :3, :3]), axis=1)
        assert np.sqrt(np.mean(angle**2)) < 0.03
        assert np.sqrt(np.mean(np.sum((result.poses[tau][:, :3, 3] - truth[:, :3, 3]) ** 2, 1))) < 0.006


@pytest.mark.parametrize("demos, message", [
    (np.zeros((5, 4, 4)), "list of N×4×4"), ([np.zeros((5, 4, 3))], "must be N×4×4"),
    ([np.tile(2 * np.eye(4), (5, 1, 1))], "rigid transforms"), ([], "at least 1")])
def test_learn_poses_refuses_bad_input(demos, message):
    with pytest.raises(ValueError, match=message):
        tr.learn_poses(demos)
