"""Servo and demo under interruption, leftovers, foreign or busy output folders and careless input (issue 12)."""

from __future__ import annotations

import json
import os
import signal
import threading
from pathlib import Path

import numpy as np
import pytest

from fusionservo._folders import MARKER, output_lock
from fusionservo.cli import Terminated, main
from fusionservo.data.scene import Scene
from fusionservo.loop import servo


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene.load("builtin:coffee", 32)


class Policy:
    """A Python policy that holds the camera still and raises ``error`` at call ``at`` (1-based)."""

    name = "still"

    def __init__(self, error: BaseException | None = None, at: int = 0):
        self.error, self.at, self.calls = error, at, 0

    def __call__(self, current, desired):
        self.calls += 1
        if self.calls == self.at:
            raise self.error
        return np.zeros(6)


def files(folder: Path) -> set[str]:
    """Every file under ``folder``, hidden ones included, as paths relative to it."""
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


def listed(summary: dict) -> set[str]:
    """What a report's summary lists, plus the summary itself and the folder's kind marker."""
    return ({"summary.json", MARKER, *summary["figures"]}
            | {f"mcap/{Path(r['mcap']).name}" for r in summary["episodes"] if r["mcap"]})


@pytest.mark.parametrize("error", [KeyboardInterrupt(), SystemExit(3)])
def test_an_interrupt_in_a_policy_stops_the_job_at_once(scene, tmp_path, error):
    policy = Policy(error, at=5)  # the second episode's second step (three steps each)
    with pytest.raises(type(error)):
        servo.run_episodes(scene, policy, servo.start_poses(scene, 3, 1), mcap_dir=tmp_path,
                           settings=servo.LoopSettings(max_steps=3))
    assert policy.calls == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["still_000.mcap"]  # the cut episode leaves no log


def test_an_exception_in_a_policy_still_stops_only_its_episode(scene):
    policy = Policy(RuntimeError("model exploded"), at=2)
    res = servo.run_episodes(scene, policy, servo.start_poses(scene, 2, 1), settings=servo.LoopSettings(max_steps=3))
    assert [r.stop_reason for r in res] == ["invalid_command", "max_steps"]


def test_ctrl_c_while_rust_renders_is_not_swallowed(scene):
    """SIGINT mostly lands while the Rust loop renders; Python raises it at the policy's next call."""
    # Python's own Ctrl-C handler, whatever an earlier test in this process left installed: in the
    # full suite this test saw no KeyboardInterrupt (the episode ran to its end), alone it did.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    policy = Policy()
    timer = threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            servo.run_episodes(scene, policy, servo.start_poses(scene, 1, 1), settings=servo.LoopSettings(max_steps=200_000))
    finally:
        timer.cancel()
        restored = signal.getsignal(signal.SIGINT)
        signal.signal(signal.SIGINT, previous)
    assert restored is signal.default_int_handler


def test_an_interrupted_servo_writes_the_finished_episodes(scene, tmp_path):
    policy = Policy(KeyboardInterrupt(), at=5)
    with pytest.raises(KeyboardInterrupt):
        servo.run_servo(scene, ["pbvs", policy], tmp_path, episodes=3, settings=servo.LoopSettings(max_steps=3),
                        progress=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["interrupted"] == "KeyboardInterrupt"
    assert [r["controller"] for r in summary["episodes"]] == ["pbvs"] * 3 + ["still"]
    assert summary["aggregate"]["still"]["episodes"] == 1 and summary["figures"] == []
    assert files(tmp_path) == listed(summary)


def test_the_cli_exits_130_on_ctrl_c(tmp_path, monkeypatch, capsys):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(servo, "run_servo", interrupted)
    monkeypatch.setattr("fusionservo.demo.run_demo", interrupted)
    assert main(["servo", "--size", "32", "--controller", "pbvs", "--out", str(tmp_path / "s")]) == 130
    assert main(["demo", "--quick", "--out", str(tmp_path / "d")]) == 130
    assert capsys.readouterr().err.splitlines() == ["fusionservo: interrupted"] * 2


@pytest.mark.parametrize("stop, status", [(KeyboardInterrupt, 130), (Terminated, 143)])
@pytest.mark.parametrize("failure", [RuntimeError, ValueError])
def test_a_library_failing_while_it_unwinds_an_interrupt_still_exits_as_interrupted(
        tmp_path, monkeypatch, capsys, stop, status, failure):
    # torch.save does this: its zip writer's __exit__ raises RuntimeError over our SIGTERM
    def interrupted_inside_a_library(*args, **kwargs):
        try:
            raise stop
        finally:
            raise failure("unexpected pos 4026048 vs 4025936")

    monkeypatch.setattr(servo, "run_servo", interrupted_inside_a_library)
    assert main(["servo", "--size", "32", "--controller", "pbvs", "--out", str(tmp_path / "s")]) == status
    assert capsys.readouterr().err.splitlines()[-1].startswith("fusionservo: ")


def test_a_rerun_leaves_only_what_its_summary_lists(scene, tmp_path):
    settings = servo.LoopSettings(max_steps=5)
    servo.run_servo(scene, ["pbvs"], tmp_path, episodes=3, settings=settings, progress=False)
    # What a killed run leaves: a half-written log, a stale one, a summary's temporary file.
    (tmp_path / "mcap" / "pbvs_007.mcap.partial").write_bytes(b"half")
    (tmp_path / "mcap" / "old-policy_000.mcap").write_bytes(b"stale")
    (tmp_path / ".summary.json.1a2b3c4d.tmp").write_text("{")
    (tmp_path / "notes.txt").write_text("the user's own file")
    summary = servo.run_servo(scene, ["ibvs"], tmp_path, episodes=2, settings=settings, mcap=True, progress=False)
    assert files(tmp_path) == listed(summary) | {"notes.txt"}
    assert len(summary["episodes"]) == 2 and len(list((tmp_path / "mcap").iterdir())) == 2
    summary = servo.run_servo(scene, ["ibvs"], tmp_path, episodes=1, settings=settings, mcap=False, progress=False)
    assert files(tmp_path) == listed(summary) | {"notes.txt"}


@pytest.mark.parametrize("command", ["servo", "demo"])
def test_out_must_be_a_folder_of_its_own_kind(tmp_path, capsys, command):
    args = (["servo", "--size", "32", "--controller", "pbvs", "--episodes", "1", "--max-steps", "3"] if command == "servo"
            else ["demo", "--quick"]) + ["--quiet", "--out"]
    a_file = tmp_path / "f"
    a_file.write_text("x")
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "precious.txt").write_text("keep me")
    expected = {str(a_file): "is a file", str(a_file / "sub"): "which is a file",
                str(foreign): f"files that are not a fusionservo {command} report (precious.txt)"}
    for out, message in expected.items():
        assert main([*args, out]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.splitlines()) == 1
    assert os.listdir(foreign) == ["precious.txt"] and a_file.read_text() == "x"


@pytest.mark.parametrize("command", [["servo", "--size", "32", "--controller", "pbvs", "--episodes", "1"], ["demo", "--quick"]])
def test_a_second_writer_is_refused(tmp_path, capsys, command):
    with output_lock(tmp_path / "r"):
        assert main([*command, "--quiet", "--out", str(tmp_path / "r")]) == 2
    assert f"{tmp_path / 'r'} is being written by another fusionservo process (pid {os.getpid()})" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_errors_name_the_users_folder_not_a_hidden_file(tmp_path, capsys):
    (tmp_path / ".r.lock").mkdir()  # the lock file cannot be opened
    assert main(["servo", "--size", "32", "--controller", "pbvs", "--quiet", "--out", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.strip() == f"fusionservo servo: error: --out {tmp_path / 'r'} cannot be written: Is a directory"


@pytest.mark.parametrize("episodes", ["0", "-3"])
def test_episodes_must_be_at_least_one(tmp_path, capsys, episodes):
    assert main(["servo", "--size", "32", "--controller", "pbvs", "--episodes", episodes, "--quiet",
                 "--out", str(tmp_path / "r")]) == 2
    assert capsys.readouterr().err.strip() == (f"fusionservo servo: error: episodes must be an integer ≥ 1 "
                                               f"(start poses of the sampled scenario), got {episodes}")
    assert not (tmp_path / "r").exists()


def test_scene_that_is_a_folder(tmp_path, capsys):
    assert main(["servo", "--scene", str(tmp_path), "--controller", "pbvs", "--out", str(tmp_path / "r")]) == 2
    assert f"scene {tmp_path} is a folder; expected an image file" in capsys.readouterr().err


def test_messages_print_numbers_plainly(scene):
    from fusionservo.loop.photometric import plane_depth

    with pytest.raises(ValueError) as e:
        Scene.load("builtin:coffee", (np.int64(4), np.int64(40)))
    assert str(e.value) == "image size must be integers ≥ 8 (H, W), got [4, 40]"
    with pytest.raises(ValueError) as e:  # the plane behind the camera
        plane_depth(scene.K, scene.size, np.array([0.0, 0.0, 1.0]), np.float64(-0.5))
    assert "np." not in str(e.value) and "n = [0.0, 0.0, 1.0]" in str(e.value)


def test_a_policy_that_does_not_fit_the_scene_is_refused_before_the_loop(scene, tmp_path):
    class Fake:
        maps, path, image_size = [], "fake.onnx", (40, 40)

        def __call__(self, current, desired):
            raise AssertionError("never called")

    policy = servo.PolicyController(Fake())
    with pytest.raises(ValueError, match=r"policy fake.onnx takes 40×40 images .*, the scene is 32×32"):
        servo.run_servo(scene, ["pbvs", policy], tmp_path / "r", episodes=1, progress=False)
    assert not (tmp_path / "r").exists()
    with pytest.raises(ValueError, match="takes 40×40 images"):
        servo.run_episodes(scene, policy, servo.start_poses(scene, 1, 1))
