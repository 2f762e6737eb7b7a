"""The live runner (``fusionservo live``) against the simulator's own episodes, the UR driver
against a recording stand-in of ur_rtde, and its bad-input errors."""

from __future__ import annotations

import json
import sys
import time
import types
from pathlib import Path

import cv2
import numpy as np
import pytest

from fusionservo import geometry as g
from fusionservo.cli import main
from fusionservo.data.scene import Scene
from fusionservo.live.camera import CameraError, OpenCVCamera
from fusionservo.live.controllers import ImageController, Pbvs
from fusionservo.live.runner import LiveSettings, run_live
from fusionservo.live.sim import SimCamera, SimRobot
from fusionservo.live.ur import URRobot, flange_twist, pose_of_tcp
from fusionservo.loop.photometric import PhotometricServo
from fusionservo.loop.servo import LoopSettings, run_episodes, start_poses

SIZE = 48
DT = 0.01  # a fast control rate keeps the real-time runs short


@pytest.fixture(scope="module")
def scene():
    return Scene.load("builtin:coffee", SIZE)


def write_video(path: Path, frames: np.ndarray) -> None:
    """A lossless (FFV1) video of RGB ``frames``: the same bytes come back."""
    h, w = frames.shape[1:3]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 1 / DT, (w, h))
    for f in frames:
        out.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    out.release()


def test_a_video_of_the_simulators_frames_gives_back_the_same_bytes(scene, tmp_path):
    frames = scene.render(start_poses(scene, 3, 1))
    write_video(tmp_path / "v.avi", frames)
    cam = OpenCVCamera(str(tmp_path / "v.avi"))
    for f in frames:
        np.testing.assert_array_equal(cam.read()[0], f)
    with pytest.raises(CameraError, match="end of the video"):
        cam.read()


def test_an_image_policy_fed_the_episodes_video_retraces_servo(scene, tmp_path):
    # Same images in, same commands out: photometric servoing sees only the frames.
    start = start_poses(scene, 1, 1000)[0]
    settings = LoopSettings(robot="ur5", dt=DT, max_steps=25)
    (ep,) = run_episodes(scene, PhotometricServo.for_scene(scene), start, settings=settings)
    write_video(tmp_path / "episode.avi", scene.render(ep.poses))
    robot = SimRobot(scene, start, settings)
    r = run_live(OpenCVCamera(str(tmp_path / "episode.avi")), robot, ImageController(PhotometricServo.for_scene(scene)),
                 robot.desired_image, LiveSettings(rate=1 / DT, max_steps=25))
    assert r.stop_reason == "max_steps" and len(r.commanded) == 25
    np.testing.assert_array_equal(np.array(r.commanded), ep.commanded_twist[1:])
    np.testing.assert_array_equal(np.array(r.poses), ep.poses[:-1])
    np.testing.assert_array_equal(robot.state().pose, ep.poses[-1])


@pytest.mark.parametrize("controller, exact", [("pbvs", True), ("ibvs", False)])
def test_live_cli_with_a_video_file_reproduces_servo(scene, tmp_path, controller, exact):
    from jsonschema import Draft7Validator
    from mcap.reader import make_reader

    start = start_poses(scene, 1, 1000)[0]
    (ep,) = run_episodes(scene, controller, start, settings=LoopSettings(dt=DT, max_steps=30))
    write_video(tmp_path / "episode.avi", scene.render(ep.poses))
    out = tmp_path / "live"
    assert main(["live", "--camera", str(tmp_path / "episode.avi"), "--robot", "sim", "--controller", controller,
                 "--size", str(SIZE), "--rate", str(1 / DT), "--max-steps", "30", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stop_reason"] == "max_steps" and summary["steps"] == 30
    t = np.load(out / "trajectory.npz")
    compare = np.testing.assert_array_equal if exact else (lambda a, b: np.testing.assert_allclose(a, b, rtol=0, atol=1e-12))
    compare(t["commanded"], ep.commanded_twist[1:])  # IBVS projects its points in numpy, the loop in Rust: 1e-16 apart
    compare(t["poses"], ep.poses[:-1])
    counts: dict[str, int] = {}
    with open(out / summary["mcap"], "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            Draft7Validator(json.loads(schema.data)).validate(json.loads(message.data))
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts == {"/camera/image": 30, "/servo/twist": 30, "/camera/pose": 30, "/tf": 30, "/servo/errors": 30}


def test_the_logs_schemas_are_the_loops(tmp_path):
    crate = Path(__file__).parents[1] / "crates" / "fusionservo-sim" / "schemas"
    ours = Path(__file__).parents[1] / "py" / "fusionservo" / "live" / "schemas"
    for p in ours.glob("*.json"):
        assert p.read_bytes() == (crate / p.name).read_bytes(), p.name


def test_sim_camera_run_converges_and_dry_run_sends_nothing(scene, tmp_path):
    start = start_poses(scene, 1, 5)[0]
    (ep,) = run_episodes(scene, "pbvs", start, lam=1.0, settings=LoopSettings(robot="free"))
    robot = SimRobot(scene, start, LoopSettings(robot="free"))
    r = run_live(SimCamera(robot), robot, Pbvs(g.pose_to_matrix(scene.reference_pose), 1.0), robot.desired_image,
                 clock=robot.clock, realtime=False)
    assert ep.stop_reason == r.stop_reason == "converged" and len(r.commanded) == len(ep.commanded_twist) - 1
    dry = SimRobot(scene, start, LoopSettings(robot="free"))
    r = run_live(SimCamera(dry), dry, Pbvs(g.pose_to_matrix(scene.reference_pose), 1.0), dry.desired_image,
                 LiveSettings(max_steps=5, dry_run=True), clock=dry.clock, realtime=False)
    assert r.stop_reason == "max_steps" and dry.twists_sent == 0 and len(r.commanded) == 5
    np.testing.assert_array_equal(dry.state().pose, g.pose_to_matrix(start))


class StallingCamera:
    """The simulator's view, until read ``stall_at``: then the driver hangs for ``hang`` s and hands back its last frame."""

    def __init__(self, robot, stall_at: int, hang: float):
        self.robot, self.stall_at, self.hang, self.reads, self.last = robot, stall_at, hang, 0, None

    def read(self):
        self.reads += 1
        if self.reads > self.stall_at:
            time.sleep(self.hang)
            return self.last
        self.last = (self.robot.image() if hasattr(self.robot, "image") else np.zeros((SIZE, SIZE, 3), np.uint8), time.monotonic())
        return self.last


def raising_after(n: int):
    calls = []

    def controller(current, desired, state):
        calls.append(1)
        if len(calls) > n:
            raise RuntimeError("model exploded")
        return np.full(6, 0.001)
    return controller


def test_sim_stops_on_a_stalled_camera_and_on_a_raising_controller(scene):
    start = start_poses(scene, 1, 5)[0]
    robot = SimRobot(scene, start, LoopSettings(dt=DT))
    r = run_live(StallingCamera(robot, 4, 3 * DT), robot, Pbvs(g.pose_to_matrix(scene.reference_pose), 0.25),
                 robot.desired_image, LiveSettings(rate=1 / DT))
    assert r.stop_reason == "stale_frame" and robot.twists_sent == 4 and robot.stopped
    robot = SimRobot(scene, start, LoopSettings(dt=DT))
    r = run_live(SimCamera(robot), robot, raising_after(3), robot.desired_image, LiveSettings(rate=1 / DT),
                 clock=robot.clock, realtime=False)
    assert r.stop_reason == "invalid_command" and "model exploded" in r.stop_detail
    assert robot.twists_sent == 3 and robot.stopped


class RecordingRTDE:
    """A stand-in for ur_rtde's ``rtde_control`` and ``rtde_receive``: records every call with its time."""

    def __init__(self):
        self.calls: list[tuple[float, str, tuple]] = []
        self.tcp = [0.3, -0.2, 0.5, 0.1, -2.9, 0.2]
        rec = self

        class Control:
            def __init__(self, host):
                rec.calls.append((time.monotonic(), "connect", (host,)))

            def __getattr__(self, name):
                return lambda *a: rec.calls.append((time.monotonic(), name, a))

        class Receive(Control):
            def getActualTCPPose(self):
                return list(rec.tcp)

            def getActualQ(self):
                return [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]

        self.control = types.SimpleNamespace(RTDEControlInterface=Control)
        self.receive = types.SimpleNamespace(RTDEReceiveInterface=Receive)

    def times(self, name: str) -> list[float]:
        return [t for t, n, _ in self.calls if n == name]


@pytest.fixture
def rtde(monkeypatch):
    fake = RecordingRTDE()
    monkeypatch.setitem(sys.modules, "rtde_control", fake.control)  # what `import rtde_control` finds
    monkeypatch.setitem(sys.modules, "rtde_receive", fake.receive)
    return fake


MOUNT = np.array([[0, -1, 0, 0.03], [1, 0, 0, -0.01], [0, 0, 1, 0.05], [0, 0, 0, 1.0]])


def test_flange_twist_moves_the_camera_as_the_camera_twist_does():
    # Independent reference: move the camera by exp(h·ξ) and difference the flange's poses.
    b_T_e = pose_of_tcp([0.3, -0.2, 0.5, 0.1, -2.9, 0.2])
    xi, h = np.array([0.02, -0.01, 0.03, 0.2, -0.1, 0.3]), 1e-6
    moved = b_T_e @ MOUNT @ g.se3_exp(h * xi) @ np.linalg.inv(MOUNT)
    v = (moved[:3, 3] - b_T_e[:3, 3]) / h
    w = g.so3_log(moved[:3, :3] @ b_T_e[:3, :3].T) / h
    np.testing.assert_allclose(flange_twist(xi, b_T_e, MOUNT), np.concatenate([v, w]), atol=1e-6)


def test_ur_driver_sends_speedl_within_limits_and_the_watchdog_stops_it(rtde):
    period = 0.02
    ur = URRobot("192.0.2.1", MOUNT, period)
    for _ in range(3):
        ur.send_twist(np.array([1.0, 0, 0, 0, 0, 0]), period)
        time.sleep(period)
    time.sleep(5 * period)
    (stop,) = rtde.times("speedStop")
    last = rtde.times("speedL")[-1]
    assert 2 * period <= stop - last <= 2 * period + 0.015 and ur.watchdog_stops == 1
    v, a, dt = next(args for _, n, args in rtde.calls if n == "speedL")
    assert max(abs(x) for x in v[:3]) == pytest.approx(0.2) and a == 0.25 and dt == period  # clamped to 0.2 m/s
    ur.close()
    assert [n for _, n, _ in rtde.calls][-4:] == ["speedStop", "stopScript", "disconnect", "disconnect"]


@pytest.mark.parametrize("failure", ["camera", "controller"])
def test_a_stalled_camera_or_raising_controller_stops_the_ur_within_2_periods(rtde, failure):
    period = 0.02
    ur = URRobot("192.0.2.1", MOUNT, period)
    desired = np.zeros((SIZE, SIZE, 3), np.uint8)
    camera = StallingCamera(ur, 3, 6 * period) if failure == "camera" else StallingCamera(ur, 10 ** 6, 0)
    controller = raising_after(10 ** 6 if failure == "camera" else 3)
    r = run_live(camera, ur, controller, desired, LiveSettings(rate=1 / period, v_max=0.1, w_max=0.1))
    assert r.stop_reason == ("stale_frame" if failure == "camera" else "invalid_command")
    sends, stops = rtde.times("speedL"), rtde.times("speedStop")
    assert len(sends) == 3 and stops and stops[0] - sends[-1] <= 2 * period + 0.015
    ur.close()


def test_ur_driver_stops_the_arm_when_a_command_fails(rtde, monkeypatch):
    ur = URRobot("192.0.2.1", MOUNT, 0.02)
    monkeypatch.setattr(rtde, "tcp", [float("nan")] * 6)
    with pytest.raises(ValueError):
        ur.send_twist(np.zeros(6), 0.02)
    assert rtde.times("speedStop") and not rtde.times("speedL")
    ur.close()


@pytest.mark.parametrize("extra, message", [
    (["--camera", "no/such/camera.avi"], "neither a device index"),
    (["--camera", "sim", "--desired", "missing.png"], "not a readable image"),
    (["--camera", "sim", "--desired", "WRONG"], "expected the same size"),
    (["--camera", "sim", "--robot", "ur:192.0.2.1", "--hand-eye", "x.json"], "only --robot sim knows"),
    (["--camera", "sim", "--robot", "kuka"], "--robot must be sim or ur:HOST"),
    (["--camera", "sim", "--controller", "nonsense"], "--controller must be"),
    (["--camera", "sim", "--robot", "ur:192.0.2.1", "--controller", "p.onnx"], "needs the camera mount"),
])
def test_bad_input_exits_2_with_a_clear_message(tmp_path, capsys, extra, message):
    wrong = tmp_path / "wrong.png"
    cv2.imwrite(str(wrong), np.zeros((SIZE + 1, SIZE, 3), np.uint8))
    args = ["live", "--controller", "pbvs", "--size", str(SIZE), "--max-steps", "2", "--out", str(tmp_path / "o")]
    extra = [str(wrong) if a == "WRONG" else a for a in extra]
    if "--controller" in extra:
        i = args.index("--controller")
        del args[i:i + 2]
    assert main(args + extra) == 2
    assert message in capsys.readouterr().err


def test_capture_desired_saves_the_cameras_frame_for_a_later_run(scene, tmp_path, capsys):
    frames = scene.render(start_poses(scene, 2, 3))
    write_video(tmp_path / "v.avi", frames)
    assert main(["live", "--camera", str(tmp_path / "v.avi"), "--capture-desired", str(tmp_path / "desired.png")]) == 0
    np.testing.assert_array_equal(cv2.cvtColor(cv2.imread(str(tmp_path / "desired.png")), cv2.COLOR_BGR2RGB), frames[0])
    assert json.loads(capsys.readouterr().out)["size"] == [SIZE, SIZE]
    assert main(["live", "--camera", "sim", "--capture-desired", str(tmp_path / "d.png")]) == 2
    assert "reads a real camera" in capsys.readouterr().err
    assert main(["live", "--camera", "sim", "--out", str(tmp_path / "o")]) == 2
    assert "--controller is required" in capsys.readouterr().err
