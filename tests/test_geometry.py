"""fusionservo.geometry against scipy, the papers' equations and closed-loop convergence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.linalg import expm, logm
from scipy.spatial.transform import Rotation

from fusionservo import geometry as g

N = 5000
RNG = np.random.default_rng(0)

# Seed 000 §4.3: the online test's desired and initial camera poses.
DESIRED = np.array([-0.46224, -0.45865, 0.74603, 0.07905, -0.01007, -0.84502])
INITIAL = np.array([-0.47159, -0.46760, 0.54849, -0.02763, 0.26327, -1.26799])


def random_angles(n: int) -> np.ndarray:
    a = RNG.uniform(-math.pi, math.pi, (n, 3))
    a[:, 1] /= 2.05  # θ inside (−π/2, π/2): away from gimbal lock
    return a


def random_poses(n: int) -> np.ndarray:
    return np.hstack([RNG.uniform(-1, 1, (n, 3)), random_angles(n)])


def twist_hat(xi: np.ndarray) -> np.ndarray:
    m = np.zeros((4, 4))
    w = xi[3:]
    m[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
    m[:3, 3] = xi[:3]
    return m


def errors(current: np.ndarray, desired: np.ndarray) -> tuple[float, float]:
    d = np.linalg.inv(current) @ desired
    return float(np.linalg.norm(d[:3, 3])), float(np.linalg.norm(Rotation.from_matrix(d[:3, :3]).as_rotvec()))


def simulate(law, lam: float, dt: float, steps: int, initial=INITIAL, desired=DESIRED) -> list[tuple[float, float]]:
    t, td = g.pose_to_matrix(initial), g.pose_to_matrix(desired)
    out = [errors(t, td)]
    for _ in range(steps):
        t = g.integrate_twist(t, law(t, td, lam), dt)
        out.append(errors(t, td))
    return out


class TestRotations:
    def test_euler_matches_scipy_intrinsic_zyx(self):
        a = random_angles(N)
        ref = Rotation.from_euler("ZYX", a[:, ::-1]).as_matrix()
        np.testing.assert_allclose(g.euler_to_matrix(a), ref, atol=1e-14)

    def test_matrix_to_euler_matches_scipy(self):
        a = random_angles(N)
        r = Rotation.from_euler("ZYX", a[:, ::-1]).as_matrix()
        np.testing.assert_allclose(g.matrix_to_euler(r), a, atol=1e-9)

    def test_so3_exp_matches_scipy(self):
        tu = RNG.normal(size=(N, 3))
        np.testing.assert_allclose(g.so3_exp(tu), Rotation.from_rotvec(tu).as_matrix(), atol=1e-13)

    def test_so3_log_matches_scipy(self):
        r = Rotation.random(N, random_state=1)
        np.testing.assert_allclose(g.so3_log(r.as_matrix()), r.as_rotvec(), atol=1e-9)

    @pytest.mark.parametrize("eps", [0.0, 1e-12, 1e-8, 1e-4])
    def test_so3_log_near_pi_and_zero(self, eps):
        axes = Rotation.random(200, random_state=2).as_rotvec()
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        for theta in (math.pi - eps, eps):
            r = g.so3_exp(axes * theta)
            back = g.so3_log(r)
            np.testing.assert_allclose(np.linalg.norm(back, axis=1), theta, atol=1e-9)
            np.testing.assert_allclose(g.so3_exp(back), r, atol=1e-12)


class TestSE3:
    def test_pose_round_trip(self):
        p = random_poses(N)
        np.testing.assert_allclose(g.matrix_to_pose(g.pose_to_matrix(p)), p, atol=1e-9)

    def test_se3_exp_matches_expm(self):
        xi = np.hstack([RNG.normal(size=(500, 3)), RNG.normal(size=(500, 3))])
        ours = g.se3_exp(xi)
        ref = np.stack([expm(twist_hat(x)) for x in xi])
        np.testing.assert_allclose(ours, ref, atol=1e-10)

    def test_se3_log_matches_logm(self):
        p = random_poses(500)
        t = g.pose_to_matrix(p)
        ours = g.se3_log(t)
        for x, m in zip(ours, t):
            ref = np.real(logm(m))
            # logm is the principal logarithm: the same as ours inside the cut locus.
            if np.linalg.norm(x[3:]) < math.pi - 1e-3:
                np.testing.assert_allclose(twist_hat(x), ref, atol=1e-8)

    def test_log_exp_round_trip(self):
        t = g.pose_to_matrix(random_poses(N))
        np.testing.assert_allclose(g.se3_exp(g.se3_log(t)), t, atol=1e-12)

    def test_integrate_twist_is_right_multiplication(self):
        t = g.pose_to_matrix(random_poses(200))
        xi = RNG.normal(size=(200, 6))
        out = g.integrate_twist(t, xi, 0.04)
        ref = np.stack([m @ expm(0.04 * twist_hat(x)) for m, x in zip(t, xi)])
        np.testing.assert_allclose(out, ref, atol=1e-10)

    def test_batch_dimensions_broadcast(self):
        p = random_poses(12).reshape(3, 4, 6)
        m = g.pose_to_matrix(p)
        assert m.shape == (3, 4, 4, 4)
        np.testing.assert_array_equal(m[1, 2], g.pose_to_matrix(p[1, 2]))
        v = g.label_velocity(p, DESIRED, 0.25)
        assert v.shape == (3, 4, 6)
        np.testing.assert_allclose(v[2, 3], g.label_velocity(p[2, 3], DESIRED))

    def test_large_batches_match_small_ones(self):
        # Large batches run in parallel without the GIL: same numbers as one by one.
        p = random_poses(5000)
        big = g.se3_log(g.pose_to_matrix(p))
        small = np.stack([g.se3_log(g.pose_to_matrix(x)) for x in p[:50]])
        np.testing.assert_array_equal(big[:50], small)


def label_reference(current: np.ndarray, desired: np.ndarray, lam: float) -> np.ndarray:
    """Seed 000 Alg. 3 written out with scipy, signs corrected (CONVENTIONS.md)."""
    tc, td = g.pose_to_matrix(current), g.pose_to_matrix(desired)
    d = np.linalg.inv(tc) @ td
    t_h, tu = d[:3, 3], Rotation.from_matrix(d[:3, :3]).as_rotvec()
    return lam * np.concatenate([t_h + np.cross(t_h, tu), tu])


class TestLaws:
    def test_label_law_matches_the_paper_with_signs_flipped(self):
        cur, des = random_poses(300) * 0.3, random_poses(300) * 0.3
        ours = g.label_velocity(cur, des, 0.25)
        ref = np.stack([label_reference(c, d, 0.25) for c, d in zip(cur, des)])
        np.testing.assert_allclose(ours, ref, atol=1e-9)
        np.testing.assert_allclose(g.label_velocity_printed(cur, des, 0.25), -ref, atol=1e-9)

    def test_matrices_and_vectors_give_the_same_label(self):
        cur, des = random_poses(100), random_poses(100)
        np.testing.assert_allclose(
            g.label_velocity(g.pose_to_matrix(cur), g.pose_to_matrix(des), 0.3), g.label_velocity(cur, des, 0.3), atol=1e-12
        )

    def test_corrected_label_law_converges_exponentially(self):
        lam, dt = 1.0, 0.002
        err = simulate(g.label_velocity, lam, dt, 1500)
        t0, r0 = err[0]
        for k in (500, 1000, 1500):
            expected = math.exp(-lam * k * dt)
            assert err[k][0] / t0 == pytest.approx(expected, rel=0.02)
            assert err[k][1] / r0 == pytest.approx(expected, rel=0.02)

    def test_printed_label_law_diverges(self):
        err = simulate(g.label_velocity_printed, 1.0, 0.002, 2500)
        # CONVENTIONS: |t| grows as exp(+λt); after 5 s it is 100× larger, and θu grows too.
        assert err[-1][0] > 100 * err[0][0]
        assert err[-1][1] > err[0][1]

    def test_pbvs_converges_exponentially_on_a_straight_line(self):
        lam, dt = 0.72, 0.01
        t, td = g.pose_to_matrix(INITIAL), g.pose_to_matrix(DESIRED)
        start, goal = t[:3, 3].copy(), td[:3, 3]
        direction = (start - goal) / np.linalg.norm(start - goal)
        for _ in range(1000):
            t = g.integrate_twist(t, g.pbvs_velocity(t, td, lam), dt)
            off = (t[:3, 3] - goal) - direction * np.dot(t[:3, 3] - goal, direction)
            assert np.linalg.norm(off) < 1e-3
        te, re = errors(t, td)
        assert te < 1e-3 * np.linalg.norm(start - goal) and re < 1e-3

    @pytest.mark.parametrize("interaction", ["current", "desired", "mean"])
    def test_ibvs_converges_on_four_points(self, interaction):
        square = np.array([[-0.1, -0.1, 0], [0.1, -0.1, 0], [0.1, 0.1, 0], [-0.1, 0.1, 0]], float)
        desired = g.pose_to_matrix([0, 0, 0.5, math.pi, 0, 0])
        t = g.pose_to_matrix([0.05, -0.03, 0.6, 3.0, 0.1, 0.3])

        def project(T):
            c = np.linalg.inv(T)
            q = square @ c[:3, :3].T + c[:3, 3]
            return q[:, :2] / q[:, 2:], q[:, 2]

        sd, zd = project(desired)
        for _ in range(1500):
            s, z = project(t)
            v = g.ibvs_velocity(s, sd, z, 1.0, interaction, desired_depths=zd)
            t = g.integrate_twist(t, v, 0.01)
        te, re = errors(t, desired)
        assert te < 1e-5 and re < 1e-5

    def test_ibvs_is_batched(self):
        s = RNG.normal(size=(7, 4, 2)) * 0.1
        sd = RNG.normal(size=(7, 4, 2)) * 0.1
        z = RNG.uniform(0.4, 0.8, (7, 4))
        batch = g.ibvs_velocity(s, sd, z, 0.5)
        np.testing.assert_allclose(batch[3], g.ibvs_velocity(s[3], sd[3], z[3], 0.5))

    def test_ibvs_matches_the_pseudo_inverse_formula(self):
        s = RNG.normal(size=(5, 2)) * 0.1
        sd = RNG.normal(size=(5, 2)) * 0.1
        z = RNG.uniform(0.4, 0.8, 5)
        rows = []
        for (x, y), zz in zip(s, z):
            rows.append([-1 / zz, 0, x / zz, x * y, -(1 + x * x), y])
            rows.append([0, -1 / zz, y / zz, 1 + y * y, -x * y, -x])
        ref = -0.5 * np.linalg.pinv(np.array(rows), rcond=1e-6) @ (s - sd).ravel()
        np.testing.assert_allclose(g.ibvs_velocity(s, sd, z, 0.5), ref, atol=1e-12)


class TestSaturation:
    @settings(max_examples=200, deadline=None)
    @given(arrays(np.float64, 6, elements=st.floats(-20, 20)))
    def test_limits_and_direction(self, twist):
        s = g.saturate(twist, 1.0, math.pi / 2)
        assert np.all(np.abs(s[:3]) <= 1.0 + 1e-12) and np.all(np.abs(s[3:]) <= math.pi / 2 + 1e-12)
        k = np.linalg.norm(s) / max(np.linalg.norm(twist), 1e-300)
        np.testing.assert_allclose(s, twist * k, atol=1e-9)
        if np.all(np.abs(twist[:3]) <= 1) and np.all(np.abs(twist[3:]) <= math.pi / 2):
            np.testing.assert_array_equal(s, twist)

    def test_defaults_are_visp_s(self):
        s = g.saturate([2.0, 0, 0, 0, 0, 0])
        np.testing.assert_allclose(s, [1.0, 0, 0, 0, 0, 0])
        s = g.saturate([0, 0, 0, 0, 0, math.pi])
        np.testing.assert_allclose(s, [0, 0, 0, 0, 0, math.pi / 2])


class TestHomography:
    def test_maps_projected_plane_points(self):
        K = np.array([[300.0, 0, 113], [0, 310, 113], [0, 0, 1]])
        w1 = g.pose_to_matrix([0, 0, 0.75, math.pi, 0, 0])
        w2 = g.pose_to_matrix([0.03, -0.02, 0.7, math.pi - 0.05, 0.04, 0.2])
        c2c1 = np.linalg.inv(w2) @ w1
        # Table plane z = 0: in camera 1, n₁ = R₁ᵀ(0, 0, −1) (towards the plane), d = 0.75.
        n1 = w1[:3, :3].T @ np.array([0, 0, -1.0])
        H = g.plane_homography(K, c2c1, n1, 0.75)
        pts = np.column_stack([RNG.uniform(-0.2, 0.2, (100, 2)), np.zeros(100), np.ones(100)])

        def pix(w):
            q = (np.linalg.inv(w) @ pts.T)[:3].T @ K.T
            return q[:, :2] / q[:, 2:]

        p1, p2 = pix(w1), pix(w2)
        m = np.column_stack([p1, np.ones(100)]) @ H.T
        np.testing.assert_allclose(m[:, :2] / m[:, 2:], p2, atol=1e-8)


class TestBadInput:
    @pytest.mark.parametrize(
        "fn, args, match",
        [
            (g.euler_to_matrix, ([1.0, 2.0],), r"angles must have shape \(\.\.\., 3\), got \(2,\)"),
            (g.pose_to_matrix, (np.zeros((5, 7)),), r"pose must have shape \(\.\.\., 6\)"),
            (g.pose_to_matrix, ([0, 0, np.nan, 0, 0, 0],), "pose must be finite"),
            (g.pose_to_matrix, (np.array(["a"] * 6),), "pose must be a numeric array"),
            (g.matrix_to_pose, (np.diag([2.0, 2, 2, 1]),), "orthonormal"),
            (g.se3_log, (np.eye(3),), r"T must have shape \(\.\.\., 4, 4\)"),
            (g.se3_log, (np.diag([1.0, 1, 1, 2]),), "bottom row"),
            (g.so3_log, (np.diag([1.0, 1, -1]),), "det"),
            (g.matrix_to_euler, (np.ones((3, 3)),), "orthonormal"),
            (g.so3_exp, ([np.inf, 0, 0],), "theta_u must be finite"),
            (g.se3_exp, (np.zeros(5),), "xi must have shape"),
            (g.integrate_twist, (np.eye(4), np.zeros(6), np.nan), "dt must be finite"),
            (g.integrate_twist, (np.stack([np.eye(4)] * 3), np.zeros((2, 6)), 0.1), "do not broadcast"),
            (g.label_velocity, (np.zeros(5), np.zeros(6)), r"current must have shape \(\.\.\., 6\) or \(\.\.\., 4, 4\)"),
            (g.label_velocity_printed, (np.zeros(6), np.eye(4) * 3), "desired"),
            (g.pbvs_velocity, (np.zeros(6), np.zeros(6), np.nan), "lam must be finite"),
            (g.saturate, (np.zeros(6), 0.0), "v_max must be a finite number > 0"),
            (g.saturate, (np.zeros(6), 1.0, -1.0), "w_max"),
            (g.saturate, (np.zeros(4),), "twist must have shape"),
            (g.ibvs_velocity, (np.zeros((4, 2)), np.zeros((4, 2)), np.ones(4), 1.0, "bogus"), "interaction must be"),
            (g.ibvs_velocity, (np.zeros((4, 2)), np.zeros((4, 2)), np.ones(4), 1.0, "mean"), "needs desired_depths"),
            (g.ibvs_velocity, (np.zeros((4, 2)), np.zeros((3, 2)), np.ones(4)), "desired_points must have shape"),
            (g.ibvs_velocity, (np.zeros((4, 2)), np.zeros((4, 2)), -np.ones(4)), "depths must be finite and positive"),
            (g.ibvs_velocity, (np.zeros((0, 2)), np.zeros((0, 2)), np.ones(0)), r"P ≥ 1"),
            (g.plane_homography, (np.eye(3), np.eye(4), [0, 0, 1.0], -1.0), "d must be finite and > 0"),
            (g.plane_homography, (np.eye(3), np.eye(4), [0, 0, 2.0], 1.0), "unit vector"),
            (g.plane_homography, (np.zeros((3, 3)), np.eye(4), [0, 0, 1.0], 1.0), "invertible"),
        ],
    )
    def test_rejected_with_a_clear_message(self, fn, args, match):
        with pytest.raises(ValueError, match=match):
            fn(*args)


class TestReliability:
    """Issue 12: huge but finite input, gains, bool arrays and deep arrays give ValueError, never NaN."""

    @pytest.mark.parametrize(
        "call",
        [
            lambda: g.so3_exp([1e308, 0, 0]),
            lambda: g.se3_exp([0, 0, 0, 1e200, 0, 0]),
            lambda: g.integrate_twist(np.eye(4), np.ones(6) * 1e300, dt=1e10),
            lambda: g.label_velocity([1e308, 0, 0, 0, 0, 0], [-1e308, 0, 0, 0, 0, 0]),
            lambda: g.pbvs_velocity([100.0, 0, 0, 0, 0, 0], DESIRED, 1e308),
            lambda: g.plane_homography(np.eye(3), g.se3_exp([1.0, 0, 0, 0, 0, 0]), [1.0, 0, 0], 5e-324),
        ],
    )
    def test_overflow_is_a_value_error_not_nan(self, call):
        with pytest.raises(ValueError, match=r"row 0 of .* gives a non-finite result \(float64 overflows\)"):
            call()

    def test_the_largest_finite_results_are_still_returned(self):
        # No magnitude bound but overflow: 1e150 rad is a valid (if odd) rotation vector.
        r = g.so3_exp([1e150, 0, 0])
        np.testing.assert_allclose(r, Rotation.from_rotvec([1e150, 0, 0]).as_matrix(), atol=1e-12)
        np.testing.assert_allclose(g.pose_to_matrix([1e300, 0, 0, 0, 0, 0])[0, 3], 1e300)

    @pytest.mark.parametrize("lam", [-0.25, 0.0, -np.inf, np.nan, [0.25, -1.0]])
    @pytest.mark.parametrize("law", [g.label_velocity, g.label_velocity_printed, g.pbvs_velocity])
    def test_pose_laws_need_a_positive_gain(self, law, lam):
        with pytest.raises(ValueError, match="lam must be"):
            law(np.stack([INITIAL, INITIAL]), DESIRED, lam)
        with pytest.raises(ValueError, match="lam must be"):  # an empty batch hides no bad gain
            law(np.zeros((0, 6)), DESIRED, lam)

    def test_ibvs_needs_a_positive_gain(self):
        with pytest.raises(ValueError, match="lam must be a gain > 0, got -1.0"):
            g.ibvs_velocity(np.zeros((4, 2)), np.ones((4, 2)) * 0.1, np.ones(4), -1.0)

    def test_pair_dataset_refuses_bad_gains(self, tmp_path):
        from fusionservo.data.dataset import generate
        from fusionservo.data.scene import Scene
        from fusionservo.data.torch_data import PairDataset

        ds = generate(tmp_path / "ds", Scene.load("builtin:coffee", 32), n=6, progress=False)
        for lam in (-1.0, 0.0, float("inf"), True):
            with pytest.raises(ValueError, match="lam must be a finite number > 0"):
                PairDataset(ds, "train", lam=lam)
        # Finite in float64 but past float32, the labels' type.
        with pytest.raises(ValueError, match="beyond float32"):
            PairDataset(ds, "train", lam=1e300)
        assert np.isfinite(PairDataset(ds, "train", lam=2.0).labels).all()

    @pytest.mark.parametrize(
        "call, name",
        [
            (lambda: g.so3_exp(np.array([True, False, True])), "theta_u"),
            (lambda: g.pose_to_matrix(np.zeros(6, bool)), "pose"),
            (lambda: g.integrate_twist(np.eye(4), np.zeros(6), True), "dt"),
            (lambda: g.label_velocity(INITIAL, DESIRED, np.array(True)), "lam"),
        ],
    )
    def test_bool_arrays_are_not_numbers(self, call, name):
        with pytest.raises(ValueError, match=rf"{name} must be a numeric array, got booleans \(dtype bool\)"):
            call()

    def test_bool_speed_limit_is_not_a_number(self):
        with pytest.raises(ValueError, match="v_max must be a finite number > 0, got True"):
            g.saturate(np.zeros(6), True)

    @pytest.mark.parametrize(
        "call",
        [
            lambda: g.so3_exp(np.zeros((1,) * 40 + (3,))),
            lambda: g.integrate_twist(np.eye(4), np.zeros((1,) * 40 + (6,)), 0.1),
            lambda: g.label_velocity(np.zeros((1,) * 35 + (6,)), DESIRED),
        ],
    )
    def test_too_many_dimensions_is_a_value_error(self, call):
        with pytest.raises(ValueError, match=r"must have at most 32 dimensions, got (41|36)"):
            call()

    def test_32_dimensions_still_broadcast(self):
        out = g.so3_exp(np.zeros((1,) * 31 + (3,)))
        assert out.shape == (1,) * 31 + (3, 3)
        np.testing.assert_array_equal(out.reshape(3, 3), np.eye(3))


def test_chordal_mean_against_scipy_and_symmetric_cases():
    rng = np.random.default_rng(4)
    T = g.se3_exp(rng.normal(0, 0.2, (20, 6)))
    M = g.chordal_mean(T)
    # scipy's Rotation.mean is the same chordal (Frobenius) L2 mean of the rotations
    np.testing.assert_allclose(M[:3, :3], Rotation.from_matrix(T[:, :3, :3]).mean().as_matrix(), atol=1e-10)
    np.testing.assert_allclose(M[:3, 3], T[:, :3, 3].mean(0), atol=1e-12)
    pair = g.se3_exp(np.array([[0.1, 0, 0, 0.3, 0, 0], [-0.1, 0, 0, -0.3, 0, 0]]))
    np.testing.assert_allclose(g.chordal_mean(pair), np.eye(4), atol=1e-12)  # ±θ about one axis average to none
    with pytest.raises(ValueError, match=r"\(N, 4, 4\)"):
        g.chordal_mean(np.eye(4))
