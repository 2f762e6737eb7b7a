"""Photometric visual servoing (Collewet & Marchand 2011) and the coarse-to-fine switch rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusionservo import geometry as g
from fusionservo.data.scene import Scene
from fusionservo.loop.coarse_to_fine import CoarseToFine
from fusionservo.loop.photometric import PhotometricServo, luma, plane_depth, scene_depth
from fusionservo.loop.servo import LoopSettings, run_episodes


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene.load("builtin:coffee", 64)


@pytest.fixture(scope="module")
def servo(scene: Scene) -> PhotometricServo:
    return PhotometricServo.for_scene(scene)


class TestFeature:
    def test_luma_is_bt601_unrounded(self):
        rgb = np.array([[[255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 20, 31]]], np.uint8)
        np.testing.assert_allclose(luma(rgb), [[76.245, 149.685, 29.07, 0.299 * 10 + 0.587 * 20 + 0.114 * 31]])

    def test_plane_depth_puts_every_ray_on_the_plane(self, scene: Scene):
        n, d = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0]), 0.8
        z = plane_depth(scene.K, (64, 64), n, d)
        u, v = np.meshgrid(np.arange(64.0), np.arange(64.0))
        rays = np.linalg.solve(scene.K, np.stack([u.ravel(), v.ravel(), np.ones(u.size)]))
        np.testing.assert_allclose(n @ (rays * z.ravel()), d, rtol=1e-12)
        assert z.std() > 1e-3  # the tilted plane's depth does vary across the image

    def test_scene_depth_of_the_reference_view_is_its_height(self, scene: Scene):
        np.testing.assert_allclose(scene_depth(scene), 0.746, rtol=1e-12)


class TestInteractionMatrix:
    def test_matches_finite_differences_of_rendered_views(self, scene: Scene, servo: PhotometricServo):
        # İ ≈ L_I·ξ: render wTc·exp(±h·e_k) and difference the blurred grey images (central differences).
        t0 = g.pose_to_matrix(scene.reference_pose)
        lmat = servo.interaction(scene.render(t0))
        h = 1e-3
        for k in range(6):
            xi = np.zeros(6)
            xi[k] = h
            plus, minus = (servo._interior(servo.feature(scene.render(t0 @ g.se3_exp(s * xi)))) for s in (1, -1))
            measured = (plus - minus) / (2 * h)
            corr = np.corrcoef(measured, lmat[:, k])[0, 1]
            rel = np.linalg.norm(measured - lmat[:, k]) / np.linalg.norm(lmat[:, k])
            assert corr > 0.95 and rel < 0.35, f"axis {k}: correlation {corr:.3f}, relative error {rel:.3f}"

    def test_scalar_depth_equals_constant_map(self, scene: Scene, servo: PhotometricServo):
        scalar = PhotometricServo(scene.K, 0.746)
        np.testing.assert_allclose(scalar.interaction(scene.image), servo.interaction(scene.image), rtol=1e-12)


class TestServo:
    def test_converges_from_a_small_offset(self, scene: Scene):
        # μ = 0.001: at 64×64 the default μ = 0.01 slows the coupled (v_x, ω_y) modes to 0.1·λ.
        servo = PhotometricServo.for_scene(scene, mu=0.001)
        start = g.pose_to_matrix(scene.reference_pose) @ g.pose_to_matrix([0.004, -0.003, 0.005, 0.01, -0.01, 0.03])
        r = run_episodes(scene, servo, start, settings=LoopSettings(robot="free", max_steps=300))[0]
        assert r.translation_error[-1] < r.translation_error[0] / 10
        assert r.rotation_error[-1] < r.rotation_error[0] / 10
        assert servo.last_cost < 0.1 * servo.cost(scene.render(start), scene.image)

    def test_cost_of_a_uniform_image_is_variance_plus_bias(self, scene: Scene, servo: PhotometricServo):
        # mean((g − I*)²) = var(I*) + (g − mean I*)² = contrast/2 + bias²: a uniform grey g stays g under the blur.
        uniform = np.full_like(scene.image, 100)
        mean = servo._interior(servo.feature(scene.image)).mean()
        expected = servo.contrast(scene.image) / 2 + (100 - mean) ** 2
        assert servo.cost(uniform, scene.image) == pytest.approx(expected, rel=1e-9)

    def test_zero_error_gives_zero_twist_and_cost(self, scene: Scene, servo: PhotometricServo):
        np.testing.assert_array_equal(servo(scene.image, scene.image), np.zeros(6))
        assert servo.last_cost == 0.0

    def test_desired_cache_follows_the_content(self, scene: Scene):
        a = scene.image
        b = scene.render(g.pose_to_matrix(scene.reference_pose) @ g.pose_to_matrix([0.005, 0, 0, 0, 0, 0.02]))
        cached = PhotometricServo(scene.K, 0.746)
        cached(b, a)
        changed = a.copy()
        changed[:] = b  # same buffer shape, new content: the cache must notice
        np.testing.assert_allclose(cached(a, changed), PhotometricServo(scene.K, 0.746)(a, b), rtol=1e-12)

    @pytest.mark.parametrize(
        "args, match",
        [
            (dict(K=np.eye(2)), "3×3"),
            (dict(K=[[100, 1, 32], [0, 100, 32], [0, 0, 1]]), "no skew"),
            (dict(K=[[-100, 0, 32], [0, 100, 32], [0, 0, 1]]), "fx, fy > 0"),
            (dict(depth=-0.5), "positive"),
            (dict(depth=np.ones(5)), "H×W map"),
            (dict(depth=np.nan), "finite"),
            (dict(lam=0.0), "lam"),
            (dict(mu=-1.0), "mu"),
            (dict(border=0), "border"),
        ],
    )
    def test_bad_construction(self, scene: Scene, args: dict, match: str):
        kwargs = {"K": scene.K, "depth": 0.746, **args}
        with pytest.raises(ValueError, match=match):
            PhotometricServo(**kwargs)

    def test_bad_images(self, scene: Scene, servo: PhotometricServo):
        img = scene.image
        with pytest.raises(ValueError, match="uint8"):
            servo(img.astype(np.float32), img)
        with pytest.raises(ValueError, match="grayscale"):
            servo(img[..., 0], img)
        with pytest.raises(ValueError, match="same shape"):
            servo(img[:32], img)
        with pytest.raises(ValueError, match="depth map must be H×W"):
            servo(img[:32], img[:32])
        with pytest.raises(ValueError, match="border"):
            PhotometricServo(scene.K, 0.746, border=31)(img, img)


class TestCoarseToFine:
    @staticmethod
    def _switcher(costs, tau_in=1000.0, tau_out=2000.0, give_up=None) -> CoarseToFine:
        it = iter(costs)
        return CoarseToFine(lambda c, d: np.full(6, 1.0), lambda c, d: np.full(6, 2.0), tau_in, tau_out,
                            cost=lambda c, d: next(it), give_up=give_up)

    def test_hysteresis(self):
        costs = [5000, 1500, 900, 1500, 1999, 2001, 1500, 999, 3000]
        expected = ["coarse", "coarse", "fine", "fine", "fine", "coarse", "coarse", "fine", "coarse"]
        ctf = self._switcher(costs)
        img = np.zeros((4, 4, 3), np.uint8)
        commands = [ctf(img, img)[0] for _ in costs]
        assert ctf.stages == expected
        assert commands == [2.0 if s == "fine" else 1.0 for s in expected]
        assert ctf.switches == 4 and ctf.stage == "coarse"
        assert ctf.report() == {"switches": 4, "coarse_steps": 5, "fine_steps": 4, "first_fine_step": 2,
                                "gave_up_step": None}
        ctf.reset()
        assert (ctf.stage, ctf.switches, ctf.stages, ctf.costs) == ("coarse", 0, [], [])

    def test_a_coarse_stage_that_drives_away_is_given_up_for_the_episode(self):
        # The cost rises 0.151 above the coarse stage's lowest (0.50) at call 3: the fine stage
        # takes over and keeps the camera even above τ_out, until reset.
        costs = [0.60, 0.50, 0.64, 0.651, 0.90, 0.95]
        ctf = self._switcher(costs, tau_in=0.2, tau_out=0.4, give_up=0.15)
        img = np.zeros((4, 4, 3), np.uint8)
        for _ in costs:
            ctf(img, img)
        assert ctf.stages == ["coarse"] * 3 + ["fine"] * 3
        assert ctf.report()["gave_up_step"] == 3 and ctf.switches == 1
        ctf.reset()
        assert ctf.gave_up is None and ctf._lowest == math.inf
        # Falling costs never trigger it, however high they start.
        ctf = self._switcher([0.9, 0.8, 0.7, 0.6], tau_in=0.2, tau_out=0.4, give_up=0.15)
        for _ in range(4):
            ctf(img, img)
        assert ctf.stages == ["coarse"] * 4 and ctf.gave_up is None

    def test_no_chattering_between_thresholds(self):
        # A cost oscillating between τ_in and τ_out keeps whichever stage is in charge.
        ctf = self._switcher([500] + [1200, 1800] * 10)
        img = np.zeros((4, 4, 3), np.uint8)
        for _ in range(21):
            ctf(img, img)
        assert ctf.switches == 1 and set(ctf.stages[1:]) == {"fine"}

    def test_uses_the_fine_stage_cost_by_default(self, scene: Scene, servo: PhotometricServo):
        ctf = CoarseToFine(lambda c, d: np.zeros(6), servo, tau_in=1.0, tau_out=2.0)
        ctf(scene.image, scene.image)
        assert ctf.stage == "fine" and ctf.costs == [0.0]

    def test_bad_arguments(self, servo: PhotometricServo):
        with pytest.raises(ValueError, match="tau_in < tau_out"):
            CoarseToFine(servo, servo, tau_in=2000, tau_out=1000)
        with pytest.raises(ValueError, match="tau_in < tau_out"):
            CoarseToFine(servo, servo, tau_in=math.nan)
        with pytest.raises(ValueError, match="cost="):
            CoarseToFine(servo, lambda c, d: np.zeros(6))
        with pytest.raises(ValueError, match="callables"):
            CoarseToFine("pbvs", servo)
        with pytest.raises(ValueError, match="give_up must be finite and > 0"):
            CoarseToFine(servo, servo, give_up=0.0)


class TestByName:
    """``fusionservo servo --controller photometric | coarse-to-fine:POLICY`` (load_controller)."""

    def test_photometric_needs_the_scene(self, scene: Scene):
        from fusionservo.loop.servo import load_controller

        with pytest.raises(ValueError, match="needs the scene"):
            load_controller("photometric")
        assert isinstance(load_controller("photometric", scene), PhotometricServo)
        with pytest.raises(ValueError, match="coarse stage must be a .onnx/.pt policy"):
            load_controller("coarse-to-fine:pbvs", scene)
        with pytest.raises(FileNotFoundError):
            load_controller("coarse-to-fine:missing.onnx", scene)

    def test_episodes_start_coarse_and_report_their_stages(self, scene: Scene, servo: PhotometricServo):
        calls = []

        def coarse(current, desired):
            calls.append(1)
            return np.zeros(6)

        # The camera starts a few mm off: below τ_in at once, so every command is the fine stage's …
        ctf = CoarseToFine(coarse, servo)
        start = g.pose_to_matrix(scene.reference_pose) @ g.pose_to_matrix([0.002, 0, 0, 0, 0, 0])
        results = run_episodes(scene, ctf, np.stack([start, start]), settings=LoopSettings(robot="free", max_steps=5))
        for r in results:  # … in each episode afresh (reset between episodes)
            assert r.extra == {"switches": 1, "coarse_steps": 0, "fine_steps": 5, "first_fine_step": 0, "gave_up_step": None}
        assert not calls
