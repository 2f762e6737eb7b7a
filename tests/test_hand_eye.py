"""Hand-eye calibration against the simulator's known mount: synthetic pairs from the UR5's
kinematics, the mount the loop itself uses, OpenCV's five solvers; noise; bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fusionservo import _core
from fusionservo.calibration.hand_eye import METHODS, calibrate, check_pairs, load_pairs, residuals, solve
from fusionservo.calibration.synthetic import sim_mount, synthetic_pairs
from fusionservo.cli import main
from fusionservo.loop.sim import ur5_forward


def test_the_synthetic_mount_is_the_one_the_loop_moves_the_camera_with():
    """wTc of a simulated UR5 episode = wTbase · FK(q) · sim_mount(): the pairs use the loop's transform."""
    from fusionservo.data.scene import Scene
    from fusionservo.loop.servo import LoopSettings, run_episodes

    scene = Scene.load("builtin:coffee", 32)
    r = run_episodes(scene, "pbvs", scene.reference_pose + np.array([0.01, 0, 0, 0, 0, 0]),
                     settings=LoopSettings(max_steps=3))[0]
    base = np.asarray(_core.loop_defaults()["ur5_base"]).reshape(4, 4)
    np.testing.assert_allclose(base @ ur5_forward(r.joints) @ sim_mount(), r.poses, atol=1e-12)
    assert not np.allclose(sim_mount(), np.eye(4))  # a mount with an offset, not a trivial identity


@pytest.mark.parametrize("method", METHODS)
def test_noise_free_pairs_give_the_mount_within_1mm_and_01deg(method):
    p = synthetic_pairs(12, seed=3)
    x = solve(p["b_T_e"], p["c_T_t"], method)
    d = np.linalg.inv(sim_mount()) @ x
    angle = math.degrees(math.acos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1)))
    assert 1000 * np.linalg.norm(d[:3, 3]) < 1.0 and angle < 0.1, (method, d)
    r = residuals(p["b_T_e"], p["c_T_t"], x)
    assert r["ax_xb"]["motions"] == 66
    assert r["ax_xb"]["max_translation_mm"] < 1e-3 and r["ax_xb"]["max_rotation_deg"] < 1e-4
    assert r["target_in_base"]["rms_translation_mm"] < 1e-3


def test_errors_and_residuals_grow_with_the_noise():
    levels = [(0.25e-3, math.radians(0.025)), (1e-3, math.radians(0.1)), (4e-3, math.radians(0.4))]
    error = {m: [] for m in METHODS}
    resid = {m: [] for m in METHODS}
    for noise_m, noise_rad in levels:
        runs = [calibrate(**{k: v for k, v in synthetic_pairs(20, s, noise_m, noise_rad).items() if k != "e_T_c_reference"},
                          reference=sim_mount()) for s in range(4)]
        for m in METHODS:
            error[m].append(np.mean([r["methods"][m]["error_vs_reference"]["translation_mm"] for r in runs]))
            resid[m].append(np.mean([r["methods"][m]["residuals"]["ax_xb"]["rms_translation_mm"] for r in runs]))
    for m in METHODS:
        assert error[m][0] < error[m][1] < error[m][2], (m, error[m])
        assert resid[m][0] < resid[m][1] < resid[m][2], (m, resid[m])
        # The AX = XB residual is linear in the noise: ×4 noise, ×4 residual (within 25 %).
        assert 3 < resid[m][2] / resid[m][1] < 5 and 3 < resid[m][1] / resid[m][0] < 5, (m, resid[m])


def test_a_wrong_mount_has_larger_residuals_than_the_right_one():
    p = synthetic_pairs(10, seed=1, noise_m=1e-4, noise_rad=1e-4)
    off = sim_mount().copy()
    off[0, 3] += 0.005
    right, wrong = (residuals(p["b_T_e"], p["c_T_t"], x)["ax_xb"]["rms_translation_mm"] for x in (sim_mount(), off))
    assert wrong > 10 * right


def test_bad_pairs_are_refused_with_what_was_expected():
    p = synthetic_pairs(5, seed=0)
    b, c = p["b_T_e"], p["c_T_t"]
    with pytest.raises(ValueError, match="at least 3 pairs"):
        check_pairs(b[:2], c[:2])
    with pytest.raises(ValueError, match=r"N×4×4"):
        check_pairs(b[:, :3, :], c)
    with pytest.raises(ValueError, match="one pose per pair"):
        check_pairs(b, c[:4])
    sheared = b.copy()
    sheared[2, 0, 1] += 0.1
    with pytest.raises(ValueError, match=r"b_T_e\[2\] is not a rigid transform"):
        check_pairs(sheared, c)
    mirrored = c.copy()
    mirrored[1, :3, 0] *= -1
    with pytest.raises(ValueError, match=r"c_T_t\[1\] is not a rigid transform"):
        check_pairs(b, mirrored)
    nan = c.copy()
    nan[0, 0, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        check_pairs(b, nan)
    # Flange motions about one axis only (joint 6 turning): the mount's rotation about it is undetermined.
    q = np.zeros((5, 6))
    q[:, 5] = np.linspace(0, 1, 5)
    with pytest.raises(ValueError, match="two non-parallel axes"):
        check_pairs(ur5_forward(q), c)
    with pytest.raises(ValueError, match="method must be one of"):
        solve(b, c, "nope")


def test_pairs_files_and_the_command(tmp_path, capsys):
    p = synthetic_pairs(8, seed=2, noise_m=5e-4, noise_rad=5e-4)
    np.savez(tmp_path / "pairs.npz", **p)
    (tmp_path / "pairs.json").write_text(json.dumps({k: v.tolist() for k, v in p.items() if k != "e_T_c_reference"}))
    b, c, ref = load_pairs(tmp_path / "pairs.json")
    assert ref is None and np.array_equal(b, p["b_T_e"]) and np.array_equal(c, p["c_T_t"])
    assert main(["calibrate-hand-eye", "--pairs", str(tmp_path / "pairs.npz"), "--out", str(tmp_path / "he.json")]) == 0
    out = json.loads((tmp_path / "he.json").read_text())
    assert out["format_version"] == 1 and set(out["methods"]) == set(METHODS) and out["pairs"] == 8
    assert out["e_T_c"] == out["methods"][out["best"]]["e_T_c"]
    assert all(r["error_vs_reference"]["translation_mm"] < 2 for r in out["methods"].values())
    assert main(["calibrate-hand-eye", "--pairs", str(tmp_path / "pairs.json"), "--method", "park",
                 "--out", str(tmp_path / "park.json")]) == 0
    assert list(json.loads((tmp_path / "park.json").read_text())["methods"]) == ["park"]
    (tmp_path / "bad.json").write_text(json.dumps({"b_T_e": p["b_T_e"].tolist()}))
    capsys.readouterr()
    assert main(["calibrate-hand-eye", "--pairs", str(tmp_path / "bad.json"), "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert "lacks ['c_T_t']" in err and err.count("\n") == 1
    assert main(["calibrate-hand-eye", "--pairs", str(tmp_path / "pairs.txt"), "--out", str(tmp_path / "x.json")]) == 2
