"""Closed-loop servoing: UR5 kinematics, oracles on the UR5 and the free camera, stops, logs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fusionservo import geometry as g
from fusionservo.loop import servo
from fusionservo.cli import main
from fusionservo.data.scene import Scene
from fusionservo.loop.sim import ur5_forward, ur5_jacobian


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene.load("builtin:coffee", 96)


class TestUr5:
    def test_conventions_vectors(self):
        q = np.array([[0, 0, 0, 0, 0, 0], [0, -math.pi / 2, 0, -math.pi / 2, 0, 0], [0.1, -0.5, 1.0, -0.3, 0.7, 1.2]])
        t = ur5_forward(q)
        np.testing.assert_allclose(t[0, :3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-9)
        np.testing.assert_allclose(t[0, :3, 3], [-0.81725, -0.19145, -0.005491], atol=1e-6)
        np.testing.assert_allclose(t[1, :3, :3], [[-1, 0, 0], [0, 0, -1], [0, -1, 0]], atol=1e-9)
        np.testing.assert_allclose(t[1, :3, 3], [0, -0.19145, 1.001059], atol=1e-6)
        np.testing.assert_allclose(t[2, :3, 3], [-0.72943289, -0.246148004, 0.001563613], atol=1e-8)
        np.testing.assert_allclose(t[2, 0, :3], [0.109327367, -0.826735972, -0.551865164], atol=1e-8)

    def test_jacobian_matches_finite_differences(self):
        rng = np.random.default_rng(0)
        q = rng.uniform(-math.pi, math.pi, (50, 6))
        jac = ur5_jacobian(q)
        assert jac.shape == (50, 6, 6)
        h = 1e-6
        for k in range(6):
            dq = np.zeros(6)
            dq[k] = h
            tp, tm = ur5_forward(q + dq), ur5_forward(q - dq)
            v = (tp[:, :3, 3] - tm[:, :3, 3]) / (2 * h)
            w = g.so3_log(tp[:, :3, :3] @ np.swapaxes(tm[:, :3, :3], 1, 2)) / (2 * h)
            np.testing.assert_allclose(jac[:, :3, k], v, atol=1e-6)
            np.testing.assert_allclose(jac[:, 3:, k], w, atol=1e-6)

    def test_bad_joints(self):
        with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 6\)"):
            ur5_forward(np.zeros(5))
        with pytest.raises(ValueError, match="q must be finite"):
            ur5_jacobian([np.nan] * 6)


class TestLoop:
    def test_ur5_pbvs_from_20_starts_converges_tightly(self, scene):
        res = servo.run_episodes(scene, "pbvs", servo.start_poses(scene, 20, 7), lam=0.5,
                                 settings=servo.LoopSettings(max_steps=1200))
        for r in res:
            assert r.stop_reason == "converged"
            assert r.metrics["final_translation_error_m"] < 1e-4
            assert r.metrics["final_rotation_error_rad"] < 0.01 * math.pi / 180
            assert r.joints is not None and r.joints.shape == (len(r.time), 6)

    @pytest.mark.parametrize("controller", ["pbvs", "label", "ibvs"])
    def test_free_camera_converges_exponentially(self, scene, controller):
        lam, dt = 0.5, 0.04
        r = servo.run_episodes(scene, controller, servo.start_poses(scene, 1, 3), lam=lam,
                               settings=servo.LoopSettings(robot="free", max_steps=300, converge_twist=0))[0]
        k = 100
        ratio = r.translation_error[k] / r.translation_error[0]
        if controller == "ibvs":  # IBVS is exponential in the image, only roughly in the pose
            assert ratio < 1.5 * math.exp(-lam * dt * k)
        else:
            # exp(−λt) up to the first-order error of a 40 ms step (2 % here).
            assert ratio == pytest.approx(math.exp(-lam * dt * k), rel=0.05)
        assert r.translation_error[-1] < 1e-2 * r.translation_error[0]

    def test_pixel_mse_falls_to_zero_at_the_goal(self, scene):
        r = servo.run_episodes(scene, "label", servo.start_poses(scene, 1, 4), lam=0.5)[0]
        # Not to 0: µm from the goal a border column still flips between texture and fill.
        assert r.pixel_mse[0] > 50 and r.pixel_mse[-1] < 0.01 * r.pixel_mse[0]
        assert r.stop_reason == "converged" and r.translation_error[-1] < 1e-4

    def test_deterministic(self, scene):
        starts = servo.start_poses(scene, 2, 5)
        a = servo.run_episodes(scene, "ibvs", starts, lam=0.5)
        b = servo.run_episodes(scene, "ibvs", starts, lam=0.5)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x.poses, y.poses)
            np.testing.assert_array_equal(x.joints, y.joints)

    def test_policy_returning_nan_stops_without_moving(self, scene):
        start = servo.start_poses(scene, 1, 6)
        r = servo.run_episodes(scene, lambda cur, des: [math.nan] * 6, start, name="nan-policy")[0]
        assert r.stop_reason == "invalid_command" and r.metrics["steps"] == 0
        np.testing.assert_allclose(r.poses[-1], g.pose_to_matrix(start[0]), atol=1e-9)

    def test_python_policy_sees_the_images(self, scene):
        seen = []

        def policy(current, desired):
            seen.append((current.shape, desired.shape, current.dtype))
            return [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

        r = servo.run_episodes(scene, policy, servo.start_poses(scene, 1, 6), settings=servo.LoopSettings(max_steps=3))[0]
        assert seen == [((96, 96, 3), (96, 96, 3), np.uint8)] * 3 and r.stop_reason == "max_steps"

    def test_collision_stops_the_episode(self, scene):
        # Desired camera 5 mm above the table: the camera body enters the 1 cm safety margin.
        low = np.array([0.0, 0.0, 0.005, math.pi, 0.0, 0.0])
        r = servo.run_episodes(scene, "pbvs", scene.reference_pose, desired=low, lam=1.0)[0]
        assert r.stop_reason == "collision" and "table" in r.stop_detail

    def test_policy_exceptions_stop_safely(self, scene):
        def broken(current, desired):
            raise RuntimeError("model exploded")

        r = servo.run_episodes(scene, broken, servo.start_poses(scene, 1, 6))[0]
        assert r.stop_reason == "invalid_command" and "model exploded" in r.stop_detail


class TestOutputs:
    def test_mcap_logs_validate_against_their_schemas(self, scene, tmp_path):
        from jsonschema import Draft7Validator
        from mcap.reader import make_reader

        r = servo.run_episodes(scene, "pbvs", servo.start_poses(scene, 1, 8), lam=1.0, mcap_dir=tmp_path, image_every=4,
                               settings=servo.LoopSettings(max_steps=40))[0]
        counts: dict[str, int] = {}
        with open(r.mcap, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages():
                assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
                Draft7Validator(json.loads(schema.data)).validate(json.loads(message.data))
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
        steps = len(r.time)
        assert counts["/camera/pose"] == steps and counts["/servo/twist"] == steps and counts["/servo/errors"] == steps
        assert counts["/robot/joint_states"] == steps and counts["/camera/image"] == len(range(0, steps, 4))
        assert counts["/tf"] == steps + 1 and counts["/servo/summary"] == 1

    def test_servo_cli_writes_a_report(self, tmp_path, capsys):
        assert main(["servo", "--size", "64", "--controller", "pbvs", "--controller", "ibvs", "--episodes", "3",
                     "--max-steps", "60", "--quiet", "--out", str(tmp_path)]) == 0
        summary = json.loads((tmp_path / "summary.json").read_text())
        assert len(summary["episodes"]) == 6
        row = summary["episodes"][0]
        for key in ("controller", "stop_reason", "steps", "final_translation_error_m", "final_rotation_error_rad", "final_pixel_mse"):
            assert key in row
        assert set(summary["aggregate"]) == {"pbvs", "ibvs"} and "success_rate" in summary["aggregate"]["pbvs"]
        for fig in summary["figures"]:
            assert (tmp_path / fig).stat().st_size > 5000
        assert len(list((tmp_path / "mcap").glob("*.mcap"))) == 6
        json.loads(capsys.readouterr().out)

    @pytest.mark.parametrize("scenario, controller, initial_error, decay", [
        # Seed 000's online test on the UR5: 0.198 m, λ = 0.25 for 1000 steps of 40 ms.
        ("seed000-online", "label", 0.198, math.exp(-0.25 * 40)),
        # ViSP's runs are short: 150 steps at λ = 0.5 and 200 steps at λ = 1 (40 ms each).
        ("visp-ibvs-4pts", "ibvs", None, 2 * math.exp(-0.5 * 6)),
        ("visp-servoSimu3D-cdMc", "pbvs", None, math.exp(-1 * 8)),
    ])
    def test_named_scenarios(self, scene, tmp_path, scenario, controller, initial_error, decay):
        from fusionservo.loop.scenarios import SCENARIOS, VispScenario

        sc = SCENARIOS[scenario]
        if isinstance(sc, VispScenario):
            a, b = sc.poses()
            initial_error = np.linalg.norm((np.linalg.inv(a) @ b)[:3, 3])
        summary = servo.run_servo(scene, [controller], tmp_path, scenario=scenario, mcap=False, progress=False)
        (row,) = summary["episodes"]
        assert row["final_translation_error_m"] < 1.1 * decay * initial_error

    def test_bad_controller(self):
        with pytest.raises(ValueError, match="controller must be one of"):
            servo.load_controller("nope")
        assert main(["servo", "--controller", "missing.onnx", "--out", "/tmp/x"]) == 2


def test_legend_labels_drop_shared_folders():
    from fusionservo.loop.report import legend_labels

    names = ["pbvs", "/r/abl/no-fusion/seed0/export/model.onnx", "/r/abl/surf/seed0/export/model.onnx"]
    assert legend_labels(names) == {"pbvs": "pbvs", names[1]: "no-fusion/seed0/export/model.onnx",
                                    names[2]: "surf/seed0/export/model.onnx"}
    assert legend_labels(["/a/b/c/d/e/model.pt"]) == {"/a/b/c/d/e/model.pt": "c/d/e/model.pt"}
    assert legend_labels(["/x/same.onnx", "/x/same.onnx"]) == {"/x/same.onnx": "/x/same.onnx"}


def test_map_smoothing_averages_the_current_maps_and_restarts_each_episode():
    """PolicyController(map_smoothing=α) feeds Ā_t = α·Ā_{t−1} + (1 − α)·A_t; α = 0 is the map itself."""
    seen = []

    class FakePolicy:
        maps = ["surf"]
        path = "fake.onnx"

        def maps_of(self, rgb):
            return {"surf": np.full((1, 2, 2), rgb[0, 0, 0], np.uint8)}

        def __call__(self, current, desired, maps):
            seen.append(int(maps["surf"][0][0, 0, 0]))
            return np.zeros(6)

    desired = np.zeros((2, 2, 3), np.uint8)
    frames = [np.full((2, 2, 3), v, np.uint8) for v in (100, 200, 200)]
    c = servo.PolicyController(FakePolicy(), map_smoothing=0.5)
    for f in frames:
        c(f, desired)
    c.reset()
    c(frames[1], desired)
    assert seen == [100, 150, 175, 200]
    seen.clear()
    plain = servo.PolicyController(FakePolicy())
    for f in frames:
        plain(f, desired)
    assert seen == [100, 200, 200]
    with pytest.raises(ValueError, match="map_smoothing"):
        servo.PolicyController(FakePolicy(), map_smoothing=1.0)
