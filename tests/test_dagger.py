"""DAgger (issue 11): visited states labelled by the law and mixed into fresh pairs, fine-tuning
from a run's network, and one round end to end on a tiny policy."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from fusionservo import geometry as g
from fusionservo.cli import main
from fusionservo.data.fresh_pairs import FreshPairs
from fusionservo.data.sampler import PoseSampler
from fusionservo.data.scene import Scene
from fusionservo.learn.run_folder import RunError, load_run
from fusionservo.learn.train import train

from test_learning_fixtures import make_dataset


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    ds = make_dataset(tmp_path_factory.mktemp("dg") / "ds", n=8, size=32)
    return {"data": str(ds.root), "preset": "servo", "arch": "ribeiro", "input_size": 32, "batch_size": 8, "epochs": 1,
            "train_pairs_per_epoch": 16, "val_pairs": 8, "eval_pairs": 8, "norm_pairs": 16, "progress": False}


def test_states_join_every_epoch_with_law_labels():
    scene = Scene.load("builtin:coffee", 32)
    ref = g.pose_to_matrix(scene.reference_pose)
    current = ref[None] @ g.pose_to_matrix(np.array([[0.01, 0, 0, 0, 0.013, 0], [0, 0.002, 0, 0.001, 0, 0.02]]))
    desired = np.stack([ref, ref])
    data = FreshPairs(scene, PoseSampler(), 6, seed=0, epoch=0, lam=0.25, chunk=4, states=(desired, current))
    assert len(data) == 8
    k = [int(np.flatnonzero(np.all(np.isclose(data.current, c), axis=(1, 2)))[0]) for c in current]
    np.testing.assert_allclose(data.labels[k], g.label_velocity(current, desired, 0.25), rtol=1e-6, atol=1e-9)
    x, _ = data[k[0]]
    np.testing.assert_array_equal((x[3:6] * 255).round().byte().numpy(), scene.render(current[0]).transpose(2, 0, 1))
    with pytest.raises(ValueError, match=r"states must be two \(N, 4, 4\)"):
        FreshPairs(scene, PoseSampler(), 6, 0, 0, 0.25, states=(desired[:, :3], current))


def test_fine_tuning_starts_from_the_init_run(base, tmp_path):
    src = train({**base, "out": tmp_path / "src"})
    tuned = train({**base, "out": tmp_path / "tuned", "init_run": str(src), "lr": 1e-12, "seed": 5})
    (_, a), (meta, b) = load_run(src), load_run(tuned)
    assert meta["derived"]["init"] == {"mode": "fine-tune", "run": str(src)}
    # A vanishing learning rate keeps the weights of the run fine-tuned (same normalization buffers too).
    for key, value in a.state_dict().items():
        assert torch.allclose(value.float(), b.state_dict()[key].float(), atol=1e-6), key
    with pytest.raises(RunError, match="to fine-tune it"):
        train({**base, "out": tmp_path / "other", "init_run": str(src), "input_size": 40})
    with pytest.raises(ValueError, match="excludes pretrained"):
        train({**base, "out": tmp_path / "both", "init_run": str(src), "stage1_run": str(src)})


def test_rollouts_in_several_processes_visit_the_same_states(base, tmp_path, monkeypatch):
    import fusionservo.policy
    from fusionservo.data.dataset import load
    from fusionservo.learn.dagger import collect_states
    from fusionservo.learn.export import export

    policy = export(train({**base, "out": tmp_path / "src"}), "onnx")
    scene = load(base["data"]).scene()
    loads = []
    real_load = fusionservo.policy.load_policy
    monkeypatch.setattr(fusionservo.policy, "load_policy", lambda *a, **k: loads.append(a) or real_load(*a, **k))
    one = collect_states(policy, scene, starts=3, steps=8, every=3, progress=False)
    assert len(loads) == 1  # one process: the network is loaded once for its three episode groups
    two = collect_states(policy, scene, starts=3, steps=8, every=3, progress=False, workers=2)
    assert 3 <= len(one[1]) <= 3 * 3 and one[1].shape[1:] == (4, 4)
    np.testing.assert_array_equal(one[0], two[0])
    np.testing.assert_array_equal(one[1], two[1])
    # Several scenes: start k on scene k mod 2 (here twice the same scene: the same states, regrouped).
    both = collect_states(policy, [scene, scene], starts=3, steps=8, every=3, progress=False)
    assert sorted(map(tuple, both[1].reshape(len(both[1]), -1))) == sorted(map(tuple, one[1].reshape(len(one[1]), -1)))


def test_one_round_end_to_end(base, tmp_path, capsys):
    src = train({**base, "out": tmp_path / "src"})
    assert main(["dagger", "--run", str(src), "--out", str(tmp_path / "d1"), "--starts", "2", "--steps", "6",
                 "--every", "2", "--epochs", "1", "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out)["epochs_completed"] == 1
    states = list((src / "dagger").glob("states_*.npz"))
    assert len(states) == 1
    with np.load(states[0]) as f:
        assert 2 <= len(f["current"]) <= 2 * 3 and f["current"].shape[1:] == (4, 4)
        assert f["desired"].shape == f["current"].shape
    meta = json.loads((tmp_path / "d1" / "config.json").read_text())
    assert meta["config"]["fresh_states"] == str(states[0]) and meta["config"]["init_run"] == str(src)
    assert main(["dagger", "--run", str(tmp_path / "d1"), "--out", str(tmp_path / "d2"), "--starts", "2", "--steps", "6",
                 "--every", "2", "--epochs", "1", "--pairs", "8", "--quiet"]) == 0
    assert json.loads((tmp_path / "d2" / "config.json").read_text())["config"]["train_pairs_per_epoch"] == 8
    with np.load(states[0]) as first, np.load(next((tmp_path / "d1" / "dagger").glob("states_*.npz"))) as second:
        n1 = len(first["current"])
        assert len(second["current"]) > n1  # round 2 keeps round 1's states and adds its own
        np.testing.assert_array_equal(second["current"][:n1], first["current"])
    assert main(["dagger", "--run", str(src), "--out", str(tmp_path / "d3"), "--starts", "0"]) == 2
    assert main(["dagger", "--run", str(src), "--out", str(tmp_path / "d3"), "--workers", "0"]) == 2
    assert main(["dagger", "--run", str(src), "--out", str(tmp_path / "d3"), "--pairs", "0"]) == 2
