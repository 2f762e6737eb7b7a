"""Seed 002's demonstrations (issue 14 item 1): the stored views are what the scene engine renders
from the stored ground truth, the stereo pair and depth sensor are consistent with it, every
demonstration follows the task's path at its own speed from its own viewpoint, and the folder
behaves like every other output folder."""

import json
import math

import numpy as np
import pytest

from fusionservo import geometry as g
from fusionservo.data.demos import (SPEEDS, TASKS, DemoSettings, base_pose, frame_counts, generate_demos, head_camera,
                                    load_demos, object_path)

SMALL = DemoSettings(size=(40, 96), frames=24)


@pytest.fixture(scope="module")
def flip(tmp_path_factory):
    return generate_demos(tmp_path_factory.mktemp("demos") / "flip", "flip-box", SMALL, progress=False)


def test_frames_are_shared_by_speed_and_sum_to_the_total():
    assert sum(frame_counts(623)) == 623 and sum(frame_counts(1253)) == 1253
    counts = np.array(frame_counts(600))
    np.testing.assert_allclose(counts * np.array(SPEEDS), counts[0] * SPEEDS[0], rtol=0.02)  # frames ∝ 1/speed


def test_the_path_passes_through_its_keyframes_along_geodesics():
    keys = TASKS["flip-box"].keyframes
    at = object_path(keys, np.linspace(0, 1, len(keys)))
    np.testing.assert_allclose(at, np.asarray(keys), atol=1e-12)
    # Halfway through the first segment (a pure lift), smoothstep puts the box halfway up.
    half = object_path(keys, np.array([0.5 / (len(keys) - 1)]))[0]
    np.testing.assert_allclose(half[:3, 3], (keys[0][:3, 3] + keys[1][:3, 3]) / 2, atol=1e-12)
    # A roll segment turns about the box's x axis only: its angle grows monotonically.
    seg = object_path(keys, np.linspace(1, 2, 20) / (len(keys) - 1))
    roll = np.arctan2(seg[:, 2, 1], seg[:, 2, 2])
    assert np.all(np.diff(roll) >= 0) and abs(roll[-1] - math.pi / 2) < 1e-9


def test_the_head_camera_looks_down_at_the_table_centre_from_each_base():
    g_rc = head_camera()
    R = g_rc[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(R) - 1) < 1e-12
    for azimuth in (-35.0, 0.0, 35.0):
        g_wc = base_pose(azimuth) @ g_rc
        origin, axis = g_wc[:3, 3], g_wc[:3, 2]
        hit = origin - axis * origin[2] / axis[2]  # where the optical axis meets the table top z = 0
        assert np.linalg.norm(hit[:2]) < 0.15, (azimuth, hit)


def test_stored_views_are_the_scene_rendered_from_the_stored_ground_truth(flip):
    meta = flip.meta
    assert [d.info["frames"] for d in flip.demos] == frame_counts(24) and meta["objects"][0] == {"name": "box", "id": 2, "moving": True}
    for k, demo in enumerate(flip.demos):
        for t in (0, demo.info["frames"] // 2, demo.info["frames"] - 1):
            scene = flip.scene(k, t)
            left, right = scene.render_stereo(demo.g_wc, meta["baseline_m"])
            np.testing.assert_array_equal(demo.left[t], left.rgb)
            np.testing.assert_array_equal(demo.right[t], right.rgb)
            np.testing.assert_array_equal(demo.mask[t], left.mask)
            # The sensor's depth: lost pixels are NaN, the rest within 6σ of Z² noise of the truth.
            z, seen = left.depth.astype(np.float64), np.isfinite(demo.depth[t])
            sigma = json.loads(json.dumps(meta["sensor"]))["noise_per_m"] * z**2
            assert seen.mean() > 0.4 and np.all(np.abs(demo.depth[t][seen] - z[seen]) <= 6 * sigma[seen] + 1e-6)
            assert (demo.mask[t] == 2).sum() > 50  # the box is in view


def test_each_demonstration_starts_and_ends_on_the_task_and_moves_smoothly(flip):
    keys = TASKS["flip-box"].keyframes
    for demo in flip.demos:
        poses = np.asarray(demo.object_poses)[:, 0]
        np.testing.assert_allclose(poses[0], keys[0], atol=1e-9)  # the path noise is pinned at both ends
        np.testing.assert_allclose(poses[-1], keys[-1], atol=1e-9)
        phase = np.asarray(demo.phase)
        assert phase[0] == 0 and phase[-1] == 1 and np.all(np.diff(phase) > 0)  # a monotone time warp
        # Off the noise-free path by the small path noise only (σ 2 mm, 0.5°).
        off = g.se3_log(np.linalg.inv(object_path(keys, phase)) @ poses)
        assert np.abs(off[:, :3]).max() < 0.012 and np.abs(off[:, 3:]).max() < math.radians(3)
    warps = [np.asarray(d.phase)[len(d.phase) // 2] for d in flip.demos]
    assert len(set(np.round(warps, 3))) == 3  # each demonstration at its own pace
    bases = np.array([d.info["g_wr"] for d in flip.demos])
    assert len({tuple(b[:2, 3].round(3)) for b in bases}) == 3  # three viewpoints


def test_static_objects_stay_put_and_the_occluder_hides_the_box(tmp_path):
    d = generate_demos(tmp_path / "occ", "move-occluded", DemoSettings(size=(48, 96), frames=18), progress=False)
    for demo in d.demos:
        poses = np.asarray(demo.object_poses)
        np.testing.assert_array_equal(poses[:, 1], np.broadcast_to(TASKS["move-occluded"].static_poses[0], poses[:, 1].shape))
        visible = (np.asarray(demo.mask) == 2).sum((1, 2))
        assert visible.min() < 0.3 * visible.max()  # behind the board for part of the way


def test_a_rerun_returns_the_folder_and_other_parameters_are_refused(flip, tmp_path):
    before = (flip.root / "demos.json").stat().st_mtime_ns
    again = generate_demos(flip.root, "flip-box", SMALL, progress=False)
    assert (again.root / "demos.json").stat().st_mtime_ns == before
    with pytest.raises(ValueError, match="other parameters"):
        generate_demos(flip.root, "flip-box", DemoSettings(size=(40, 96), frames=24, seed=1), progress=False)
    with pytest.raises(ValueError, match="unknown task 'juggle'; choose one of flip-box"):
        generate_demos(tmp_path / "x", "juggle")
    with pytest.raises(ValueError, match="frames must be ≥ 6"):
        generate_demos(tmp_path / "x", "sweep", DemoSettings(frames=3))
    (tmp_path / "user").mkdir()
    (tmp_path / "user" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a fusionservo demonstrations"):
        generate_demos(tmp_path / "user", "sweep", DemoSettings(size=(40, 96), frames=12), overwrite=True, progress=False)


def test_a_damaged_folder_does_not_load(flip, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(flip.root, bad)
    np.save(bad / "demo_1" / "depth.npy", np.zeros((2, 40, 96), np.float32))
    with pytest.raises(ValueError, match=r"depth.npy has shape \(2, 40, 96\), expected"):
        load_demos(bad)
    meta = json.loads((bad / "demos.json").read_text())
    (bad / "demos.json").write_text(json.dumps({**meta, "format_version": 99}))
    with pytest.raises(ValueError, match="format_version 99 is not supported"):
        load_demos(bad)


def test_the_cli_writes_demonstrations_and_previews(tmp_path, capsys):
    from fusionservo.cli import main

    out = tmp_path / "door"
    assert main(["demos", "--task", "open-door", "--frames", "12", "--size", "32x64", "--quiet", "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["frames"] == frame_counts(12) and all((out / f"demo_{k}" / "preview.gif").is_file() for k in range(3))
    assert main(["demos", "--task", "open-door", "--size", "32by64", "--out", str(tmp_path / "y")]) == 2
    assert "--size must be ROWSxCOLS" in capsys.readouterr().err
