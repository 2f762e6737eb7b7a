"""Training and evaluating seed 002's pose network from the command line's API: a run folder that
resumes bit for bit, the semi-supervised term, and the error measure against analytic cases."""

import csv
import json

import numpy as np
import pytest
import torch

from fusionservo import geometry as g
from fusionservo.data.demos import DemoSettings, generate_demos
from fusionservo.learn.run_folder import RunError
from fusionservo.se3.evaluate import best_offset, evaluate_se3, project_axes
from fusionservo.se3.train import rms_errors, train_se3

TINY = {"input_size": [32, 64], "width": 4, "levels": 2, "hidden": 16, "pairs_per_epoch": 12, "batch_size": 6,
        "progress": False, "init": "none"}


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return generate_demos(tmp_path_factory.mktemp("se3t") / "d", "flip-box", DemoSettings(size=(40, 96), frames=36),
                          progress=False).root


def test_errors_are_rms_and_the_offset_is_recovered():
    rng = np.random.default_rng(0)
    true = g.se3_exp(rng.normal(0, 0.4, (20, 6)))
    T = g.se3_exp(np.array([0.02, -0.01, 0.03, 0.1, -0.2, 0.15]))
    est = true @ T
    e_pos, e_ori = rms_errors(est, true)
    assert e_ori == pytest.approx(np.linalg.norm(g.so3_log(T[:3, :3])), rel=1e-9)
    assert e_pos == pytest.approx(np.sqrt(np.mean(np.linalg.norm((true[:, :3, :3] @ T[:3, 3]), axis=1) ** 2)), rel=1e-9)
    np.testing.assert_allclose(best_offset(est, true), T, atol=1e-12)
    assert rms_errors(est, true @ best_offset(est, true)) == pytest.approx((0.0, 0.0), abs=1e-9)


def test_a_run_resumes_bit_for_bit_and_evaluates(demos, tmp_path):
    straight = train_se3({"demos": str(demos), "out": str(tmp_path / "a"), "epochs": 2, **TINY})
    train_se3({"demos": str(demos), "out": str(tmp_path / "b"), "epochs": 1, **TINY})
    resumed = train_se3({"demos": str(demos), "out": str(tmp_path / "b"), "epochs": 2, "resume": True, **TINY})
    a = torch.load(straight / "model.pt", weights_only=True)["model"]
    b = torch.load(resumed / "model.pt", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert (straight / "metrics.csv").read_text().splitlines()[1:] != [] and len((resumed / "metrics.csv").read_text().splitlines()) == 3
    m = evaluate_se3(straight)
    saved = json.loads((straight / "eval" / "metrics.json").read_text())
    assert saved["e_pos_m"] == m["e_pos_m"] and np.isfinite([m["e_pos_m"], m["e_ori_rad"]]).all()
    assert m["frames"] == 36
    for figure in ("trajectories.png", "trajectories_3d.png", "axes.png"):
        assert (straight / "eval" / figure).stat().st_size > 10_000
    with pytest.raises(RunError, match="already holds an se3 run"):
        train_se3({"demos": str(demos), "out": str(straight), "epochs": 2, **TINY})
    with pytest.raises(RunError, match="another config"):
        train_se3({"demos": str(demos), "out": str(straight), "epochs": 2, "lr": 0.5, "resume": True, **TINY})


def test_the_motion_start_fits_the_accumulated_motions_first_and_resumes_bit_for_bit(demos, tmp_path):
    cfg = {**TINY, "init": "motion", "init_epochs": 1, "init_steps": 30, "demos": str(demos)}
    straight = train_se3({**cfg, "out": str(tmp_path / "a"), "epochs": 2})
    lines = (straight / "metrics.csv").read_text().splitlines()
    header = lines[0].split(",")
    first, second = (dict(zip(header, r.split(","))) for r in lines[1:])
    assert first["target"] != "" and float(first["photo"]) == 0 and float(first["auto"]) > 0  # the decoder learns meanwhile
    assert second["target"] == "" and float(second["photo"]) > 0
    with np.load(straight / "motion_poses.npz") as z:
        assert sorted(z.files) == ["demo_0", "demo_1", "demo_2"] and z["demo_0"].shape[1:] == (4, 4)
    train_se3({**cfg, "out": str(tmp_path / "b"), "epochs": 1})
    resumed = train_se3({**cfg, "out": str(tmp_path / "b"), "epochs": 2, "resume": True})
    a = torch.load(straight / "model.pt", weights_only=True)["model"]
    b = torch.load(resumed / "model.pt", weights_only=True)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    m = evaluate_se3(straight)["accumulated_motion"]
    assert np.isfinite(list(m.values())).all() and m["aligned_e_ori_rad"] <= m["e_ori_rad"] + 1e-9
    assert evaluate_se3(tmp_path / "a")["accumulated_motion"] == m
    with pytest.raises(ValueError, match="init must be 'motion'"):
        train_se3({**cfg, "out": str(tmp_path / "x"), "init": "pca"})
    with pytest.raises(ValueError, match="init_epochs must be an integer"):
        train_se3({**cfg, "out": str(tmp_path / "x"), "init_epochs": -1})


def test_semi_supervision_adds_the_benchmark_term_after_the_motion_start(demos, tmp_path):
    run = train_se3({"demos": str(demos), "out": str(tmp_path / "s"), "mode": "semi", "epochs": 1, **TINY})
    header = (run / "metrics.csv").read_text().splitlines()[0].split(",")
    assert "bench" in header and json.loads((run / "se3.json").read_text())["mode"] == "semi"
    # The motion start's targets hold the end poses already: the term joins when the seed's objective takes over.
    run = train_se3({"demos": str(demos), "out": str(tmp_path / "m"), "mode": "semi", "epochs": 2, **TINY, "init": "motion",
                     "init_epochs": 1, "init_steps": 20})
    rows = list(csv.DictReader((run / "metrics.csv").read_text().splitlines()))
    assert rows[0]["bench"] == "" and float(rows[1]["bench"]) > 0 and rows[0]["target"] != "" and rows[1]["target"] == ""


def test_the_supervised_control_fits_the_true_poses(demos, tmp_path):
    # The position-led regression this control was tuned on (a rotation weight of 1 needs more than 20 tiny epochs).
    run = train_se3({"demos": str(demos), "out": str(tmp_path / "sup"), "mode": "supervised", "epochs": 20, "lr": 3e-3,
                     "head": "pose", "rotation": "vector", "crop": 0, "pair_sampling": "uniform", "lr_schedule": "constant",
                     "weights": {"target_rotation": 0.1, "target_translation": 1.0}, **{**TINY, "pairs_per_epoch": 60}})
    lines = (run / "metrics.csv").read_text().splitlines()
    assert lines[0].split(",") == ["epoch", "total", "supervised", "time"]
    losses = [float(r.split(",")[1]) for r in lines[1:]]
    assert losses[-1] < 0.5 * losses[0]


def test_bad_configs_are_refused(demos, tmp_path):
    with pytest.raises(ValueError, match="mode must be 'self'"):
        train_se3({"demos": str(demos), "out": str(tmp_path / "x"), "mode": "both"})
    with pytest.raises(ValueError, match=r"input_size 30×64 must be divisible"):
        train_se3({"demos": str(demos), "out": str(tmp_path / "x"), **{**TINY, "input_size": [30, 64]}})
    with pytest.raises(ValueError, match="unknown se3 config keys"):
        train_se3({"demos": str(demos), "out": str(tmp_path / "x"), "depth_of_field": 3})
    with pytest.raises(ValueError, match="needs the mask among the inputs"):
        train_se3({"demos": str(demos), "out": str(tmp_path / "x"), "head": "anchored", "inputs": "rgbd"})
    with pytest.raises(ValueError, match="inputs must be one of"):
        train_se3({"demos": str(demos), "out": str(tmp_path / "x"), "inputs": "rgb"})
    with pytest.raises(ValueError, match="'6d' needs head 'pose' or 'anchored'"):
        train_se3({"demos": str(demos), "out": str(tmp_path / "x"), "head": "twist", "rotation": "6d"})
    with pytest.raises(ValueError, match="crop .* must be 0 or a multiple of 8 with inputs 'rgbdm'"):
        train_se3({"demos": str(demos), "out": str(tmp_path / "x"), "head": "pose", "inputs": "rgbd", "crop": 16})
    for size in ([48], [48, 4], [48.0, 96], 96):
        with pytest.raises(ValueError, match="motion_size must be None"):
            train_se3({"demos": str(demos), "out": str(tmp_path / "x"), "motion_size": size})
    assert not (tmp_path / "x").exists()


def test_the_motion_start_solves_its_pairs_at_motion_size(demos, tmp_path):
    from fusionservo.data.demos import load_demos
    from fusionservo.se3.relative_motion import motion_poses
    from fusionservo.se3.train import resized_frames

    run = train_se3({**TINY, "init": "motion", "init_steps": 20, "epochs": 1, "motion_size": [48, 96], "demos": str(demos),
                     "out": str(tmp_path / "a")})
    frames, K = resized_frames(load_demos(demos), (48, 96))
    f = frames[1]
    direct = motion_poses(f["rgb"], f["depth"], f["mask"], K, f["g_wc"], steps=20, refine_steps=6)
    with np.load(run / "motion_poses.npz") as z:
        np.testing.assert_array_equal(z["demo_1"], direct)


def test_motion_sampling_draws_pairs_in_proportion_to_their_turn_and_slide():
    from scipy.spatial.transform import Rotation

    from fusionservo.se3.train import motion_weights, resolve

    poses = np.tile(np.eye(4), (4, 1, 1))
    poses[:, :3, :3] = Rotation.from_euler("z", np.array([0.0, 0.0, 0.3, 0.4])[:, None]).as_matrix()
    poses[3, :3, 3] = [0.03, 0.0, 0.04]  # the last pair also slides 5 cm: half a radian's worth at 0.1 m per radian
    rows = np.array([(0, 0, 1), (0, 1, 2), (0, 2, 3)])
    w = np.array([0.0, 0.3, 0.1 + 0.5]) + 0.02  # rest, a 0.3 rad turn, a 0.1 rad turn and a slide, each + the floor
    np.testing.assert_allclose(motion_weights([poses], rows), w / w.sum(), rtol=1e-9)
    with pytest.raises(ValueError, match="pair_sampling 'motion' .* needs init 'motion'"):
        resolve({"demos": "d", "out": "o", "pair_sampling": "motion", "init": "none"})
    with pytest.raises(ValueError, match="pair_sampling must be one of"):
        resolve({"demos": "d", "out": "o", "pair_sampling": "speed"})


def test_the_rotation_follows_the_head_unless_set():
    from fusionservo.se3.train import resolve

    base = {"demos": "d", "out": "o"}
    assert (resolve(base)["head"], resolve(base)["inputs"], resolve(base)["rotation"]) == ("anchored", "rgbdm", "6d")
    assert resolve({**base, "head": "twist"})["rotation"] == "vector"
    assert resolve({**base, "head": "pose", "rotation": "vector"})["rotation"] == "vector"
    assert (resolve(base)["crop"], resolve(base)["pair_sampling"]) == (32, "motion")
    assert (resolve({**base, "head": "twist", "inputs": "rgbd"})["crop"], resolve({**base, "init": "none"})["pair_sampling"]) \
        == (0, "uniform")  # no mask to centre a window on; no motion start to weigh pairs by


def test_a_run_from_before_a_default_changed_resumes_with_its_own_config(demos, tmp_path):
    cfg = {"demos": str(demos), **TINY, "head": "twist", "inputs": "rgbd"}
    run = train_se3({**cfg, "out": str(tmp_path / "old"), "epochs": 1})
    meta = json.loads((run / "se3.json").read_text())
    for key in ("inputs", "rotation", "crop", "pair_sampling", "lr_schedule"):  # as a run written before these keys existed
        del meta["config"][key]
    for key in ("target_rotation", "target_translation"):
        del meta["config"]["weights"][key]
    (run / "se3.json").write_text(json.dumps(meta))
    plain = {k: v for k, v in cfg.items() if k not in ("head", "inputs")}
    train_se3({**plain, "head": "twist", "out": str(run), "epochs": 2, "resume": True})  # inputs and rotation: the run's own
    assert len((run / "metrics.csv").read_text().splitlines()) == 3
    with pytest.raises(RunError, match=r"another config \(inputs differ\)"):
        train_se3({**plain, "head": "twist", "inputs": "rgbdm", "out": str(run), "epochs": 3, "resume": True})


def test_the_cli_trains_and_evaluates(demos, tmp_path, capsys):
    from fusionservo.cli import main

    out = tmp_path / "cli"
    assert main(["se3", "train", "--demos", str(demos), "--epochs", "1", "--init", "none", "--quiet", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["se3", "evaluate", "--run", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["task"] == "flip-box" and printed["total_motion"]["rotation_rad"] > 6
    assert main(["se3", "evaluate", "--run", str(tmp_path / "none")]) == 2
    assert "is not an se3 run" in capsys.readouterr().err


def test_pairs_up_to_max_gap_skip_frames_without_the_object():
    from fusionservo.se3.train import _pairs, resolve

    mask = np.ones((5, 2, 2), bool)
    mask[2] = False  # frame 2 does not show the object
    frames = [{"mask": mask, "depth": np.ones((5, 2, 2))}]
    rows = {tuple(r) for r in _pairs(frames, 2)}
    assert rows == {(0, 0, 1), (0, 3, 4), (0, 1, 3)}
    assert {tuple(r) for r in _pairs(frames)} == {(0, 0, 1), (0, 3, 4)}
    with pytest.raises(ValueError, match="max_gap"):
        resolve({"demos": "d", "out": "o", "max_gap": 0})


@pytest.mark.parametrize("net", [{"head": "twist", "inputs": "rgbd"}, {}, {"crop": 16}],
                         ids=["seed-twist-rgbd", "default-anchored-6d-rgbdm", "object-window"])
def test_the_exported_estimator_gives_the_networks_poses_without_torch(demos, tmp_path, net):
    import onnxruntime as ort

    from fusionservo.cli import main
    from fusionservo.se3.export import estimator_input, export_se3
    from fusionservo.data.demos import load_demos
    from fusionservo.se3.train import load_se3_run, predict, resized_frames

    run = train_se3({"demos": str(demos), "out": str(tmp_path / "r"), "epochs": 1, **TINY, **net})
    assert main(["se3", "export", "--run", str(run)]) == 0
    side = json.loads((run / "export" / "pose.onnx.json").read_text())
    assert side["kind"] == "fusionservo-se3-estimator" and side["parity"]["max_abs_diff"] < 1e-4
    rgbdm = net.get("inputs", "rgbdm") == "rgbdm"
    assert side["input"]["shape"][1] == (5 if rgbdm else 4) and side["mask_input"] == rgbdm
    session = ort.InferenceSession(str(run / "export" / "pose.onnx"), providers=["CPUExecutionProvider"])
    d = load_demos(demos)
    frames, _ = resized_frames(d, tuple(side["input_size"]))
    expected = predict(load_se3_run(run)[1], frames[1])[:5]
    moving = next(o["id"] for o in d.meta["objects"] if o["moving"])
    mask = lambda t: np.asarray(d.demos[1].mask[t]) == moving if rgbdm else None  # noqa: E731
    got = np.concatenate([session.run(None, {"input": estimator_input(d.demos[1].left[t], d.demos[1].depth[t], side["input_size"],
                                                                       mask(t))})[0] for t in range(5)])
    np.testing.assert_allclose(got, expected, atol=1e-4)
    with pytest.raises(ValueError, match="must end in .onnx"):
        export_se3(run, tmp_path / "pose.bin")
    with pytest.raises(ValueError, match="a frame is rgb H×W×3 uint8"):
        estimator_input(np.zeros((8, 8)), np.zeros((8, 8)), (4, 4))


def test_the_drawn_axes_are_opencvs_projection_of_the_object_frame():
    import cv2

    K = np.array([[300.0, 0, 191.5], [0, 300.0, 83.5], [0, 0, 1]])
    cTo = np.eye(4)
    cTo[:3, :3], cTo[:3, 3] = cv2.Rodrigues(np.array([0.3, -0.5, 0.2]))[0], [0.05, -0.02, 0.7]
    uv = project_axes(cTo, K, 0.1)
    points = np.vstack([np.zeros(3), 0.1 * np.eye(3)])
    ref, _ = cv2.projectPoints(points, cv2.Rodrigues(cTo[:3, :3])[0], cTo[:3, 3], K, None)
    np.testing.assert_allclose(uv, ref[:, 0], atol=1e-9)
    behind = cTo.copy()
    behind[2, 3] = -0.7
    assert project_axes(behind, K) is None
