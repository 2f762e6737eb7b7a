"""Imitation by the UR5 (issue 15 item 2): tracking the nominal object trajectory within 2 mm /
0.5°, retiming steps too fast for the wrist, correcting a grasp error in a closed loop, the
registered comparison of trajectories, the episode log, and stopping with a reason where the
plan is unreachable or collides."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fusionservo import geometry as g
from fusionservo.cli import main
from fusionservo.data.demos import DemoSettings, generate_demos
from fusionservo.imitation import Workcell, imitate, pose_errors, registered_errors, rest_on_table, track, track_closed_loop

#: CONVENTIONS "UR5 (CB3), standard DH": the independent reference for the executed poses.
DH_D = [0.089159, 0, 0, 0.10915, 0.09465, 0.0823]
DH_A = [0, -0.425, -0.39225, 0, 0, 0]
DH_ALPHA = [np.pi / 2, 0, 0, np.pi / 2, -np.pi / 2, 0]


def dh_forward(q: np.ndarray) -> np.ndarray:
    """Base→flange ``Π Rz(q_i)·Tz(d_i)·Tx(a_i)·Rx(α_i)`` in numpy."""
    T = np.eye(4)
    for qi, d, a, al in zip(q, DH_D, DH_A, DH_ALPHA):
        ct, st, ca, sa = np.cos(qi), np.sin(qi), np.cos(al), np.sin(al)
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1]])
    return T


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    # 5 fps: 10 s per demonstration (the full-size task takes 7 s at 30 fps) (at 30 fps, 150 frames roll 2π in 1.7 s, beyond π rad/s)
    return generate_demos(tmp_path_factory.mktemp("imitation") / "flip", "flip-box", DemoSettings(size=(32, 64), fps=5.0, frames=150),
                          progress=False).root


def test_ground_truth_imitation_tracks_the_nominal_within_2_mm_and_half_a_degree(demos, tmp_path):
    s = imitate(demos, tmp_path / "out")
    assert s["stop"] is None and s["tracked"] == s["steps"]
    saved = np.load(tmp_path / "out" / "trajectory.npz")
    cell = Workcell()
    executed = cell.g_wb @ np.stack([dh_forward(q) for q in saved["joints"]]) @ np.linalg.inv(cell.g_oe)
    dp, angle = pose_errors(executed, saved["nominal"])
    assert dp.max() < 2e-3 and angle.max() < np.radians(0.5)
    assert np.all(saved["joints"] >= -2 * np.pi) and np.all(saved["joints"] <= 2 * np.pi)
    # the box rolls through 2π and joint 6 does it
    assert np.ptp(saved["joints"][:, 5]) > 1.9 * np.pi
    # 50 samples per demonstration: the box turns up to ≈ 0.3 rad between samples
    assert all(e["position_m"] < 0.01 and e["rotation_rad"] < 0.1 for e in s["errors"]["vs_demonstrations"])
    assert {p.name for p in (tmp_path / "out").iterdir()} == {"summary.json", "trajectory.npz", "episode.mcap", "object_pose.png",
                                                              "joints.png"}
    assert s["duration_s"]["executed"] >= s["duration_s"]["nominal"] - 1e-9


def _resting_box(n: int) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = 0.05
    return poses


def test_a_base_out_of_reach_stops_before_any_motion():
    far = Workcell(g_wr=g.pose_to_matrix([-3.0, 0, -0.75, 0, 0, 0]))
    ex = track(_resting_box(10), far)
    assert len(ex.joints) == 0 and ex.stop.startswith("pose 0 unreachable")


def test_a_pose_out_of_reach_stops_the_motion_there():
    poses = _resting_box(40)
    poses[:, 0, 3] = np.linspace(0, 0.02, 40)
    poses[25:, 0, 3] += 1.0
    ex = track(poses)
    assert len(ex.joints) == 25 and ex.stop.startswith("pose 25 not reached")
    dp, angle = pose_errors(ex.object_poses, poses[:25])
    assert dp.max() < 2e-3 and angle.max() < np.radians(0.5)


def test_a_path_into_the_table_stops_at_the_collision():
    poses = _resting_box(60)
    poses[:, 2, 3] = np.linspace(0.15, -0.15, 60)
    ex = track(poses)
    assert ex.stop is not None and "hits the table" in ex.stop
    k = len(ex.joints)
    assert 0 < k < 60 and poses[k, 2, 3] < 0.06  # it went down to the table, not further


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="N×4×4"):
        track(np.eye(4))
    with pytest.raises(ValueError, match="target pose 0: transform must have bottom row"):
        track(2 * _resting_box(3))


def test_cli_writes_the_summary_and_refuses_to_overwrite(demos, tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["imitate", "--demos", str(demos), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["source"] == "ground truth" and summary["stop"] is None and summary["final"]["vs_nominal"]["position_m"] < 2e-3
    capsys.readouterr()
    assert main(["imitate", "--demos", str(demos), "--out", str(out)]) != 0
    assert "--overwrite" in capsys.readouterr().err
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("the user's")
    assert main(["imitate", "--demos", str(demos), "--out", str(other), "--overwrite"]) == 2
    assert "files that are not a fusionservo imitation" in capsys.readouterr().err
    assert (other / "notes.txt").read_text() == "the user's"


def _rolling_box_in_the_air(n: int, rate: float) -> np.ndarray:
    """The box 0.15 m above the table, sliding 4 cm along x while it rolls ``rate`` rad per step about x."""
    return np.stack([g.pose_to_matrix([0.04 * i / n, 0.0, 0.15, rate * i, 0.0, 0.0]) for i in range(n)])


def test_a_step_too_fast_for_the_wrist_is_retimed_or_stops_the_motion():
    poses = _rolling_box_in_the_air(20, 0.2)  # 6 rad/s of roll at 30 fps: joint 6 alone turns it
    ex = track(poses)
    assert ex.complete
    steps = np.diff(ex.times)
    fastest = np.abs(np.diff(ex.joints, axis=0)).max(1)
    assert np.allclose(steps, np.maximum(1 / 30, fastest / np.pi)) and steps.min() > 1.5 / 30
    strict = Workcell(tracking={**Workcell().tracking, "retime": False})
    stopped = track(poses, strict)
    assert len(stopped.joints) == 1 and "above the limit" in stopped.stop


def _noisy_truth(sigma: tuple[float, float], seed: int = 0):
    rng = np.random.default_rng(seed)

    def observe(step: int, g_wo: np.ndarray) -> np.ndarray:
        return g_wo @ g.se3_exp(np.r_[sigma[0] * rng.standard_normal(3), sigma[1] * rng.standard_normal(3)])

    return observe


def test_the_closed_loop_removes_a_grasp_error_the_open_loop_keeps():
    poses = _rolling_box_in_the_air(150, 0.01)
    cell = Workcell(grasp_error=g.pose_to_matrix([0.02, 0.0, 0.01, 0.0, np.radians(5), 0.0]))
    opened = track(poses, cell)
    assert opened.complete
    dp, angle = pose_errors(opened.object_poses, poses)
    assert dp.min() > 0.015 and angle.min() > np.radians(4.5)  # the open loop cannot see the hold
    closed = track_closed_loop(poses, _noisy_truth((0.003, 0.01)), cell, warmup=10)
    assert closed.complete and closed.used.all()
    dp, angle = pose_errors(closed.grasps[-1:], cell.true_grasp[None])
    assert dp[0] < 2e-3 and angle[0] < np.radians(0.5)
    dp, angle = pose_errors(closed.object_poses[-30:], poses[-30:])
    assert dp.max() < 3e-3 and angle.max() < np.radians(0.6)
    # an estimate beyond the gate never counts: the loop then keeps the assumed grasp
    wild = track_closed_loop(poses[:20], lambda step, g_wo: g_wo @ g.pose_to_matrix([0.3, 0, 0, 0, 0, 0]), cell, warmup=0)
    assert not wild.used.any() and np.allclose(wild.grasps, cell.g_oe)
    with pytest.raises(ValueError, match="observer must return a finite 4×4"):
        track_closed_loop(poses[:5], lambda step, g_wo: np.full((4, 4), np.nan), cell)
    with pytest.raises(ValueError, match="warmup"):
        track_closed_loop(poses[:5], _noisy_truth((0, 0)), cell, warmup=-1)


def test_registered_errors_compare_trajectories_through_their_demonstrations():
    truth = _rolling_box_in_the_air(30, 0.05)
    late = np.concatenate([truth[:1], truth[:-1]])  # the same poses one hidden step later
    samples = np.arange(0, 29, 2)
    e = registered_errors(late, [samples + 1], truth, [samples])
    assert e["position_m"] < 1e-12 and e["rotation_rad"] < 1e-12
    assert pose_errors(late, truth)[1].max() > 0.04  # step by step they differ by a step's roll
    assert registered_errors(late, [samples + 1], truth, [samples], steps=1) is None
    with pytest.raises(ValueError, match="same demonstrations"):
        registered_errors(late, [samples], truth, [samples[:-1]])


def test_imitating_estimates_equal_to_the_truth_matches_the_truths_imitation_and_logs_it(demos, tmp_path):
    from mcap.reader import make_reader

    from fusionservo.data.demos import load_demos

    d = load_demos(demos)
    run = tmp_path / "run"
    run.mkdir()
    np.savez(run / "motion_poses.npz", **{f"demo_{k}": np.linalg.inv(x.g_wc) @ np.asarray(x.object_poses)[:, 0]
                                         for k, x in enumerate(d.demos)})
    # without the table support, which lifts the truth's own nominal where its smoothing dips the resting box (≈ 0.2 mm)
    s = imitate(demos, tmp_path / "out", model=run, estimates="motion", image_every=10, support=False)
    assert s["stop"] is None and "accumulated pair motions" in s["source"]
    e = s["errors"]
    assert e["nominal_vs_truth"]["position_m"] < 1e-9 and e["nominal_vs_truth"]["rotation_rad"] < 1e-9
    assert e["executed_vs_truth"]["position_m"] < 2e-3 and e["executed_vs_truth"]["rotation_rad"] < np.radians(0.5)
    assert s["final"]["vs_truth"]["position_m"] < 2e-3
    with open(tmp_path / "out" / "episode.mcap", "rb") as f:
        messages = [(c.topic, json.loads(m.data)) for _, c, m in make_reader(f).iter_messages()]
    topics = [t for t, _ in messages]
    n = s["tracked"]
    assert topics.count("/object/pose") == topics.count("/robot/joint_states") == n
    assert topics.count("/camera/image") == topics.count("/camera/depth") == -(-n // 10)
    assert "/object/estimate" not in topics
    depth = next(m for t, m in messages if t == "/camera/depth")
    h, w = d.meta["size"]
    assert (depth["encoding"], depth["width"], depth["height"], depth["step"]) == ("32FC1", w, h, 4 * w)
    joints = [m for t, m in messages if t == "/robot/joint_states"]
    saved = np.load(tmp_path / "out" / "trajectory.npz")
    assert np.allclose([m["positions"] for m in joints], saved["joints"])
    with pytest.raises(ValueError, match="motion_poses.npz not found"):
        imitate(demos, tmp_path / "again", model=tmp_path, estimates="motion")
    with pytest.raises(ValueError, match="closed loop needs"):
        imitate(demos, tmp_path / "again", closed_loop=True)
    with pytest.raises(ValueError, match="estimates must be one of"):
        imitate(demos, tmp_path / "again", model=run, estimates="magic")


def test_rest_on_table_lifts_only_what_would_go_into_the_table():
    half = np.array([0.1, 0.07, 0.05])
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    poses = np.stack([g.pose_to_matrix(p) for p in ([0.0, 0.0, 0.04, 0, 0, 0], [0.1, 0.0, 0.05, np.pi / 2, 0, 0],
                                                    [0.0, 0.2, 0.30, 0.3, 0.2, 0.1])])
    lifted, lift = rest_on_table(poses, corners)
    assert np.allclose(lift, [0.01, 0.02, 0.0])  # flat 1 cm in; standing on its 0.14 m side; in the air
    assert np.allclose(lifted[:, :3, :3], poses[:, :3, :3]) and np.allclose(lifted[:, :2, 3], poses[:, :2, 3])
    assert np.allclose((lifted[:2, 2, :3] @ corners.T).min(1) + lifted[:2, 2, 3], 0.0)
    with pytest.raises(ValueError, match="V×3"):
        rest_on_table(poses, corners[:, :2])


def test_the_table_support_keeps_a_sunken_nominal_from_driving_the_wrist_into_the_table(demos, tmp_path):
    from fusionservo.data.demos import load_demos

    d = load_demos(demos)
    run = tmp_path / "run"
    run.mkdir()
    sink = g.pose_to_matrix([0, 0, -0.015, 0, 0, 0])  # every estimate 1.5 cm too low: the resting box sinks into the table
    np.savez(run / "motion_poses.npz", **{f"demo_{k}": np.linalg.inv(x.g_wc) @ sink @ np.asarray(x.object_poses)[:, 0]
                                         for k, x in enumerate(d.demos)})
    raw = imitate(demos, tmp_path / "raw", model=run, estimates="motion", support=False)
    assert raw["stop"] is not None and "hits the table" in raw["stop"] and raw["support"] is None
    held = imitate(demos, tmp_path / "held", model=run, estimates="motion")
    assert held["stop"] is None and held["support"]["lifted_steps"] > 0 and held["support"]["max_lift_m"] < 0.017  # the sink and the smoothing's dips
    assert held["errors"]["nominal_vs_truth"]["position_m"] < raw["errors"]["nominal_vs_truth"]["position_m"]


def test_the_held_object_is_a_collider_against_the_arm():
    poses = _rolling_box_in_the_air(10, 0.01)
    half = np.array([0.1, 0.07, 0.05])
    box = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    assert track(poses, Workcell().holding(box)).complete  # the flip-box's box, held axially: clear of the arm
    pole = box * [8.0, 1.0, 1.0]  # a pole 1.6 m long through the grasp reaches back into the arm
    ex = track(poses, Workcell().holding(pole))
    assert ex.stop is not None and "the held object hits link" in ex.stop
    with pytest.raises(ValueError, match="V×3"):
        Workcell().holding(box[:, :2])


def test_the_watchers_network_estimate_is_the_networks_estimate_of_the_demonstration_frame(demos, tmp_path):
    from fusionservo.data.demos import load_demos
    from fusionservo.imitation import NetworkEstimator, Watcher
    from fusionservo.imitation.sources import network_estimates
    from fusionservo.se3.train import train_se3

    # The default network takes the mask: the watcher must hand it the one it renders.
    run = train_se3({"demos": str(demos), "out": str(tmp_path / "run"), "input_size": [32, 64], "width": 4, "levels": 2,
                     "hidden": 16, "epochs": 1, "pairs_per_epoch": 12, "batch_size": 6, "progress": False, "init": "none"})
    d = load_demos(demos)
    offline = network_estimates(d, run)[0]
    watcher = Watcher(d, view=0)
    estimator = NetworkEstimator(run, watcher)
    assert estimator.model.inputs == "rgbdm"
    truth = np.asarray(d.demos[0].object_poses)[:, 0]
    for t in (0, 20, 40):
        rgb, depth, mask = watcher.frame(t, truth[t])
        # The watcher stands at demonstration 0's camera with its sensor seed: it renders that demonstration's frame.
        np.testing.assert_array_equal(rgb, d.demos[0].left[t])
        np.testing.assert_array_equal(mask, np.asarray(d.demos[0].mask[t]) == watcher.moving)
        np.testing.assert_allclose(estimator(t, truth[t]), offline[t], atol=1e-5)
