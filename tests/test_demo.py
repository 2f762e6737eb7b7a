"""The main job end to end (quick budget) and its label-law stage at full length."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fusionservo.cli import main
from fusionservo.demo import label_law_check
from fusionservo.loop.scenarios import SEED000_ONLINE


def test_label_law_stage(tmp_path):
    law = label_law_check(tmp_path, duration=12.0)
    runs = {r["law"]: r for r in law["runs"]}
    # λ = 0.25 for 12 s: the error shrinks by exp(−3) ≈ 0.05 (saturation never binds here).
    for name in ("pbvs", "label"):
        ratio = runs[name]["final_translation_error_m"] / runs[name]["initial_translation_error_m"]
        assert ratio == pytest.approx(np.exp(-3.0), rel=0.05)
    assert runs["label-printed"]["stop_reason"] == "diverged"
    # PBVS moves the camera centre on a straight line: the shortest path of the three.
    straight = np.linalg.norm(np.subtract(SEED000_ONLINE.initial[:3], SEED000_ONLINE.desired[:3]))
    assert runs["pbvs"]["path_length_m"] == pytest.approx(straight * (1 - np.exp(-3.0)), rel=1e-3)
    assert runs["label"]["path_length_m"] > runs["pbvs"]["path_length_m"]
    assert (tmp_path / "label_law.png").stat().st_size > 10_000


def test_quick_demo_writes_the_whole_report(tmp_path, capsys):
    """On a user's own photograph (a file): the pipeline is the one the default scene runs."""
    import cv2
    import skimage.data

    photo = tmp_path / "my photo.png"
    cv2.imwrite(str(photo), cv2.cvtColor(skimage.data.chelsea(), cv2.COLOR_RGB2BGR))
    tmp_path = tmp_path / "report"
    assert main(["demo", "--quick", "--quiet", "--scene", str(photo), "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["scene"] == str(photo)
    assert set(summary["offline"]) == {"no-fusion", "surf"}
    assert set(summary["servo"]["sampled"]) == {"pbvs", "photometric", "policy-no-fusion", "policy-surf", "coarse-to-fine"}
    for agg in summary["servo"].values():
        assert {"success_rate", "strict_success_rate", "median_final_translation_error_m"} <= set(next(iter(agg.values())))
    assert (tmp_path / "runs" / "surf-dagger" / "export" / "model.onnx").is_file()
    assert summary["budget"]["dagger"]["starts"] == 2 and any(s["stage"] == "dagger surf" for s in summary["stages"])
    assert (tmp_path / "data" / "maps" / "surf" / "maps.npy").is_file()
    index = (tmp_path / "index.md").read_text()
    assert "Offline evaluation" in index and "Closed loop on the UR5" in index
    for fig in ("label_law.png", "servo-sampled/pixel_mse.png", "servo-online/montage.png"):
        assert (tmp_path / fig).is_file()
    # Each scenario's budget is said above its table; the picture is an animation of desired | current | difference.
    assert summary["servo_budget"] == {"sampled": {"max_steps": 15, "dt": 0.04}, "seed000-online": {"max_steps": 20, "dt": 0.04}}
    assert "Each episode has 20 steps of 0.04 s" in index and "`max_steps` out of steps" in index
    from PIL import Image

    with Image.open(tmp_path / summary["picture"]) as gif:
        assert gif.format == "GIF" and gif.n_frames > 1 and gif.size == (3 * 128, 128)
    assert f"]({summary['picture']})" in index
    # Seed 002: demonstrations, the pose network and its errors, the UR5 imitating the three nominals.
    s2 = summary["seed002"]
    assert s2["task"] == "flip-box" and sum(s2["frames"]) == 150 and set(s2["imitation"]) == {"truth", "network", "motion"}
    assert s2["imitation"]["truth"]["stop"] is None and s2["imitation"]["truth"]["errors"]["vs_nominal"]["position_m"] < 2e-3
    assert np.isfinite(s2["pose"]["e_pos_m"]) and "## Seed 002" in index
    for fig in ("seed002/se3/eval/trajectories.png", "seed002/imitation-truth/object_pose.png"):
        assert (tmp_path / fig).is_file()
    out = capsys.readouterr().out
    assert "report written to" in out and "seed 002 flip-box" in out


def test_label_law_stage_rejects_bad_timing(tmp_path):
    with pytest.raises(ValueError, match="need dt > 0"):
        label_law_check(tmp_path, dt=-1.0)


def test_online_budget_lets_pbvs_reach_strict_success(tmp_path):
    """The demo's seed 000 online budget is enough for the PBVS oracle at λ = 0.25 to reach 1 mm / 0.1°
    (exp(−λt) from 0.198 m / 0.502 rad needs ≈ 560 steps of 0.04 s; 250 or 500 are not)."""
    from fusionservo.data.scene import Scene
    from fusionservo.demo import DemoBudget
    from fusionservo.loop.servo import LoopSettings, run_servo

    scene = Scene.load("builtin:coffee", DemoBudget().size)
    steps = DemoBudget().online_max_steps
    needed = np.log(max(0.198 / 1e-3, 0.502 / np.deg2rad(0.1))) / (0.25 * 0.04)
    assert steps > needed > 500
    agg = run_servo(scene, ["pbvs"], tmp_path / "online", scenario="seed000-online", settings=LoopSettings(max_steps=steps),
                    mcap=False, progress=False)["aggregate"]["pbvs"]
    assert agg["success_rate"] == 1.0 and agg["strict_success_rate"] == 1.0, agg
