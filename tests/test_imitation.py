"""Imitation by the UR5 (issue 15 item 2): tracking the nominal object trajectory within 2 mm /
0.5°, and stopping with a reason where the plan is unreachable or collides."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fusionservo import geometry as g
from fusionservo.cli import main
from fusionservo.data.demos import DemoSettings, generate_demos
from fusionservo.imitation import Workcell, imitate, pose_errors, track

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
    assert {p.name for p in (tmp_path / "out").iterdir()} == {"summary.json", "trajectory.npz", "object_pose.png", "joints.png"}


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
    assert summary["source"] == "ground truth" and summary["stop"] is None and summary["final"]["position_m"] < 2e-3
    capsys.readouterr()
    assert main(["imitate", "--demos", str(demos), "--out", str(out)]) != 0
    assert "--overwrite" in capsys.readouterr().err
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("the user's")
    assert main(["imitate", "--demos", str(demos), "--out", str(other), "--overwrite"]) == 2
    assert "files that are not a fusionservo imitation" in capsys.readouterr().err
    assert (other / "notes.txt").read_text() == "the user's"
