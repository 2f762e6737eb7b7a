"""Issue 12, datasets, maps, training and ablation folders: ``--overwrite`` replaces only a folder
of its own kind, one writer per folder, leftovers of killed runs cleared, a changed dataset
refused, damaged files named with the fix."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import numpy as np
import pytest

from fusionservo._folders import MARKER, check_replaceable, folder_kind, mark, output_lock
from fusionservo.cli import main
from fusionservo.data.dataset import DatasetError, generate, load
from fusionservo.data.scene import Scene
from fusionservo.learn.evaluate import evaluate
from fusionservo.learn.run_folder import RunError
from fusionservo.learn.train import train
from fusionservo.maps import MapSpec, compute_maps
from fusionservo.maps.store import load_maps

from test_learning_fixtures import make_dataset
from test_train import tiny

GEN = ["generate", "--n", "4", "--size", "32", "--quiet"]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("ds") / "ds", n=8, size=32)


def copy_dataset(ds, dst):
    import shutil

    shutil.copytree(ds.root, dst)
    return dst


class TestOverwriteOnlyItsOwnKind:
    def test_generate_overwrite_keeps_a_folder_of_user_files(self, tmp_path, capsys):
        out = tmp_path / "notds"
        out.mkdir()
        (out / "precious.txt").write_text("x")
        assert main([*GEN, "--overwrite", "--out", str(out)]) == 2
        assert (out / "precious.txt").read_text() == "x"
        err = capsys.readouterr().err
        assert "precious.txt" in err and "not a fusionservo dataset" in err and err.count("\n") == 1

    def test_a_folder_of_hidden_files_is_not_empty(self, tmp_path, capsys):
        out = tmp_path / "proj"
        (out / ".git").mkdir(parents=True)
        (out / ".env").write_text("s")
        assert main([*GEN, "--out", str(out)]) == 2
        assert (out / ".env").read_text() == "s" and ".git" in capsys.readouterr().err

    def test_generate_overwrite_keeps_a_training_run(self, data, tmp_path, capsys):
        run = train(tiny(str(data.root), tmp_path / "run", epochs=1))
        before = sorted(p.name for p in run.iterdir())
        assert main([*GEN, "--overwrite", "--out", str(run)]) == 2
        assert sorted(p.name for p in run.iterdir()) == before
        assert "holds a fusionservo run" in capsys.readouterr().err

    def test_generate_overwrite_replaces_a_dataset(self, tmp_path):
        out = tmp_path / "ds"
        assert main([*GEN, "--out", str(out)]) == 0
        assert main([*GEN, "--seed", "3", "--overwrite", "--out", str(out)]) == 0
        assert load(out).meta["seed"] == 3

    def test_maps_folder_of_other_files_is_refused(self, data, tmp_path):
        ds = load(copy_dataset(data, tmp_path / "ds"))
        (ds.root / "maps" / "seg").mkdir(parents=True)
        (ds.root / "maps" / "seg" / "notes.txt").write_text("mine")
        with pytest.raises(ValueError, match="notes.txt"):
            compute_maps(ds, MapSpec("seg"), overwrite=True, progress=False)
        assert (ds.root / "maps" / "seg" / "notes.txt").exists()

    def test_out_that_is_a_file_or_under_one(self, tmp_path, capsys):
        f = tmp_path / "file"
        f.write_text("x")
        assert main([*GEN, "--out", str(f)]) == 2
        assert "is a file" in capsys.readouterr().err
        assert main([*GEN, "--out", str(f / "sub")]) == 2
        assert "which is a file" in capsys.readouterr().err

    def test_folder_kinds_are_told_apart(self, data, tmp_path):
        assert folder_kind(data.root) == "dataset"
        assert folder_kind(tmp_path) is None
        mark(tmp_path / "rep", "servo report")
        assert folder_kind(tmp_path / "rep") == "servo report" and (tmp_path / "rep" / MARKER).is_file()
        assert check_replaceable(tmp_path / "rep", "servo report", True)
        with pytest.raises(ValueError, match="holds a fusionservo servo report"):
            check_replaceable(tmp_path / "rep", "dataset", True)


class TestOneWriterPerFolder:
    def test_second_generate_on_a_locked_folder_is_refused(self, tmp_path):
        out = tmp_path / "ds"
        with output_lock(out):
            with pytest.raises(ValueError, match="being written by another fusionservo process"):
                generate(out, Scene.load("builtin:coffee", 32), n=4, progress=False)
        assert not out.exists()
        generate(out, Scene.load("builtin:coffee", 32), n=4, progress=False)  # released: works

    def test_second_train_on_a_locked_run_is_refused(self, data, tmp_path):
        with output_lock(tmp_path / "run"), pytest.raises(ValueError, match=r"being written .*pid \d+"):
            train(tiny(str(data.root), tmp_path / "run", epochs=1))

    def test_the_lock_dies_with_its_process(self, tmp_path):
        out = tmp_path / "ds"
        code = ("import sys, time; from fusionservo._folders import output_lock\n"
                f"with output_lock({str(out)!r}):\n    print('held', flush=True); time.sleep(60)")
        p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        try:
            assert p.stdout.readline().strip() == "held"
            with pytest.raises(ValueError, match=f"pid {p.pid}"), output_lock(out):
                pass
        finally:
            p.send_signal(signal.SIGKILL)
            p.wait()
        with output_lock(out):
            pass


class TestLeftovers:
    def test_generate_clears_old_and_partial_folders(self, tmp_path):
        out = tmp_path / "ds"
        for name in (".ds.old-1234abcd", ".ds.partial-1234abcd"):
            (tmp_path / name).mkdir()
            (tmp_path / name / "images.npy").write_bytes(b"half")
        generate(out, Scene.load("builtin:coffee", 32), n=4, progress=False)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]

    def test_train_clears_a_cut_checkpoint_write(self, data, tmp_path):
        run = train(tiny(str(data.root), tmp_path / "run", epochs=1))
        (run / ".checkpoint.pt.deadbeef.tmp").write_bytes(b"half a checkpoint")
        train(tiny(str(data.root), run, epochs=2, resume=True))
        assert not list(run.glob(".*.tmp"))

    def test_a_run_killed_while_writing_its_config_can_start_again(self, data, tmp_path):
        run = tmp_path / "run"
        run.mkdir()
        (run / ".config.json.0badcafe.tmp").write_text('{"half')  # all a kill inside the first write leaves
        train(tiny(str(data.root), run, epochs=1))
        assert (run / "config.json").is_file() and not list(run.glob(".*.tmp"))
        mine = tmp_path / "mine"
        mine.mkdir()
        (mine / ".notes.tmp").write_text("the user's")  # not one of our temporaries: the folder is still refused
        with pytest.raises(RunError, match="non-empty folder that is not a run"):
            train(tiny(str(data.root), mine, epochs=1))
        assert (mine / ".notes.tmp").read_text() == "the user's"


class TestChangedDataset:
    def test_resume_and_evaluate_refuse_a_regenerated_dataset(self, tmp_path):
        root = tmp_path / "ds"
        make_dataset(root, n=8, size=32, seed=0)
        run = train(tiny(str(root), tmp_path / "run", epochs=1))
        generate(root, Scene.load("builtin:coffee", 32), n=8, seed=1, lam=0.5, progress=False, overwrite=True)
        with pytest.raises(RunError, match="has changed since"):
            train(tiny(str(root), run, epochs=2, resume=True))
        with pytest.raises(RunError, match="has changed since"):
            evaluate(run, "test", plots=False, progress=False)
        evaluate(run, "test", data=str(root), plots=False, progress=False)  # asked for explicitly
        train(tiny(str(root), run, epochs=2, resume=True, allow_dataset_change=True))

    def test_same_parameters_over_damaged_images_is_not_a_no_op(self, tmp_path):
        root = tmp_path / "ds"
        make_dataset(root, n=6, size=32)
        images = np.load(root / "images.npy", mmap_mode="r+")
        images[2, 5, 5] = 255 - images[2, 5, 5]
        images.flush()
        del images
        with pytest.raises(DatasetError, match="images.npy does not match the SHA-256.*--overwrite"):
            make_dataset(root, n=6, size=32)


def _edit_meta(root, **changes):
    meta = json.loads((root / "dataset.json").read_text())
    meta.update(changes)
    (root / "dataset.json").write_text(json.dumps(meta))


class TestDamagedDatasetMessages:
    @pytest.mark.parametrize("change, message", [
        ({"image_size": "abc"}, "image_size must be"),
        ({"n_images": 1.5}, "n_images must be"),
        ({"lambda": -1}, "lambda must be"),
        ({"files": {"images": "/etc/passwd"}}, "files must map"),
    ])
    def test_bad_fields_are_named(self, data, tmp_path, change, message):
        root = copy_dataset(data, tmp_path / "ds")
        _edit_meta(root, **change)
        with pytest.raises(DatasetError, match=message):
            load(root)

    @pytest.mark.parametrize("name", ["/etc/passwd", "../images.npy", "sub/images.npy", ".."])
    def test_files_outside_the_folder_are_not_followed(self, data, tmp_path, name):
        root = copy_dataset(data, tmp_path / "ds")
        meta = json.loads((root / "dataset.json").read_text())
        meta["files"]["images"] = name
        (root / "dataset.json").write_text(json.dumps(meta))
        with pytest.raises(DatasetError, match="plain file name inside the dataset folder"):
            load(root)

    def test_a_json_list(self, data, tmp_path):
        root = copy_dataset(data, tmp_path / "ds")
        (root / "dataset.json").write_text("[1, 2]")
        with pytest.raises(DatasetError, match="must hold a JSON object, got a JSON list"):
            load(root)

    def test_a_nan_pose_names_file_and_image(self, data, tmp_path):
        root = copy_dataset(data, tmp_path / "ds")
        poses = np.load(root / "poses.npy")
        poses[3, 1] = np.nan
        np.save(root / "poses.npy", poses)
        with pytest.raises(DatasetError, match=r"poses.npy: the pose of image 3 is not finite"):
            load(root)

    def test_a_pairs_row_out_of_range(self, data, tmp_path):
        root = copy_dataset(data, tmp_path / "ds")
        pairs = np.load(root / "pairs_val.npy")
        pairs[1, 0] = 99
        np.save(root / "pairs_val.npy", pairs)
        with pytest.raises(DatasetError, match=r"pairs_val.npy: row 1 \[99, \d+\] names an image outside 0…7"):
            load(root)

    def test_truncated_images(self, data, tmp_path):
        root = copy_dataset(data, tmp_path / "ds")
        with open(root / "images.npy", "r+b") as f:
            f.truncate(100)
        with pytest.raises(DatasetError, match="images.npy"):
            load(root)

    def test_truncated_maps_and_corrupt_maps_json(self, data, tmp_path):
        ds = load(copy_dataset(data, tmp_path / "ds"))
        compute_maps(ds, MapSpec("seg"), progress=False)
        f = ds.root / "maps" / "seg"
        with open(f / "maps.npy", "r+b") as fh:
            fh.truncate(200)
        with pytest.raises(DatasetError, match=r"maps.npy is not a readable .npy file.*--overwrite"):
            load_maps(ds, "seg")
        (f / "maps.json").write_text("{not json")
        with pytest.raises(DatasetError, match=r"maps.json is not valid JSON.*--overwrite"):
            load_maps(ds, "seg")
        compute_maps(ds, MapSpec("seg"), overwrite=True, progress=False)
        assert load_maps(ds, "seg").maps.shape[0] == ds.n_images

    def test_sizes_beyond_the_machine_are_refused_up_front(self, tmp_path, capsys):
        assert main(["generate", "--size", "100000", "--n", "4", "--quiet", "--out", str(tmp_path / "a")]) == 2
        assert "memory" in capsys.readouterr().err
        assert main(["generate", "--size", "32", "--n", "100000", "--quiet", "--out", str(tmp_path / "b")]) == 2
        assert "pairs, about" in capsys.readouterr().err

    def test_a_dataset_beyond_the_free_disk_is_refused(self, tmp_path, monkeypatch):
        import shutil

        from fusionservo.data import dataset

        monkeypatch.setattr(dataset.shutil, "disk_usage", lambda p: shutil._ntuple_diskusage(10**9, 10**9 - 10**6, 10**6))
        with pytest.raises(ValueError, match=r"--n 40 images of 227×227 need 0.0 GiB on disk; .* has 0.0 GiB free"):
            generate(tmp_path / "c", Scene.load("builtin:coffee", 227), n=40, progress=False)
        assert not (tmp_path / "c").exists()


class TestDivergingTraining:
    def test_a_huge_learning_rate_stops_with_a_clear_error(self, data, tmp_path):
        with pytest.raises(RunError, match="training diverged at epoch 1.*lower it"):
            train(tiny(str(data.root), tmp_path / "run", lr=1e30, epochs=3))
        assert not (tmp_path / "run" / "summary.json").exists()

    def test_summaries_are_strict_json(self, tmp_path):
        from fusionservo._io import write_json_atomic

        write_json_atomic(tmp_path / "s.json", {"x": float("nan"), "y": [np.float32("inf"), 1.5]})
        assert json.loads((tmp_path / "s.json").read_text(), parse_constant=pytest.fail) == {"x": None, "y": [None, 1.5]}
