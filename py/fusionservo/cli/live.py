"""``fusionservo live``: servo a camera carried by the simulator or a UR arm at a fixed rate."""

from __future__ import annotations

import argparse
import json
import math

#: Version of the ``summary.json`` the command writes.
FORMAT_VERSION = 1
#: The folder kind of its output (:mod:`fusionservo._folders`) and the files it writes there.
KIND = "live run"
FILES = ("summary.json", "trajectory.npz", "mcap/live.mcap")


def _robot(args, scene, start):
    """The robot of ``--robot`` and whether it is the simulator."""
    from ..loop.servo import LoopSettings

    if args.robot == "sim":
        from ..live.sim import SimRobot

        settings = LoopSettings(robot=args.sim_robot, dt=1.0 / args.rate, max_steps=args.max_steps + 1)
        return SimRobot(scene, start, settings), True  # towards the scene's reference pose, as the oracles
    import numpy as np

    from ..live.ur import URLimits, URRobot

    with open(args.hand_eye) as f:
        e_T_c = np.array(json.load(f)["e_T_c"], float)
    limits = URLimits(v_max=args.ur_speed[0], w_max=args.ur_speed[1], acceleration=args.ur_acceleration)
    return URRobot(args.robot[3:], e_T_c, 1.0 / args.rate, limits), False


def _camera(spec: str, robot, simulated: bool, realtime: bool):
    if spec == "sim":
        if not simulated:
            raise ValueError("--camera sim is the simulator's rendered view; it needs --robot sim")
        from ..live.sim import SimCamera

        return SimCamera(robot)
    from ..live.camera import OpenCVCamera

    return OpenCVCamera(spec, realtime=realtime)


def _desired(spec: str, robot, simulated: bool):
    import numpy as np

    if spec == "sim":
        if not simulated:
            raise ValueError("--desired sim is the simulator's view from the desired pose; with a real robot give an image file")
        return robot.desired_image
    import cv2

    bgr = cv2.imread(spec, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"--desired {spec!r} is not a readable image file (PNG, JPEG, …) nor 'sim'")
    return np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


def _capture(args: argparse.Namespace) -> int:
    """``--capture-desired FILE``: the camera's current frame (the arm at the desired pose) as the
    desired view of a later ``--desired FILE`` run; no robot is moved or contacted."""
    import cv2

    from .._io import write_bytes_atomic

    if args.camera == "sim":
        raise ValueError("--capture-desired reads a real camera (index, file or URL); the simulator's is --desired sim")
    camera = _camera(args.camera, None, False, False)
    try:
        rgb, _ = camera.read()
    finally:
        camera.close()
    ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError(f"the {rgb.shape[1]}×{rgb.shape[0]} frame could not be encoded as PNG")
    write_bytes_atomic(args.capture_desired, png.tobytes())
    print(json.dumps({"desired": str(args.capture_desired), "size": [int(rgb.shape[1]), int(rgb.shape[0])]}, indent=2))
    return 0


def _live(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    import numpy as np

    if args.capture_desired is not None:
        return _capture(args)
    for flag, value in (("--controller", args.controller), ("--out", args.out)):
        if value is None:
            raise ValueError(f"{flag} is required (except with --capture-desired)")

    from .. import geometry as g
    from .._folders import check_replaceable, mark, output_lock
    from .._io import write_json_atomic
    from ..envs.batch import load_scene
    from ..live.controllers import make_controller
    from ..live.log import LiveLog
    from ..live.runner import LiveSettings, run_live
    from ..loop.servo import start_poses

    settings = LiveSettings(rate=args.rate, v_max=args.max_speed[0], w_max=args.max_speed[1], max_steps=args.max_steps,
                            dry_run=args.dry_run, image_every=args.image_every)
    simulated = args.robot == "sim"
    if not simulated and (not args.robot.startswith("ur:") or len(args.robot) == 3):
        raise ValueError(f"--robot must be sim or ur:HOST (a UR controller's address), got {args.robot!r}")
    if not simulated and args.hand_eye is None:
        raise ValueError("--robot ur:HOST needs the camera mount: --hand-eye HAND_EYE.json (from fusionservo calibrate-hand-eye)")
    scene = load_scene(args.scene, args.size) if simulated else None
    desired_pose = g.pose_to_matrix(scene.reference_pose) if simulated else None
    controller = make_controller(args.controller, simulated, scene, desired_pose, args.lam)
    start = (args.start if args.start is not None else start_poses(scene, 1, args.seed)[0]) if simulated else None
    out = Path(args.out)
    with output_lock(out):
        check_replaceable(out, KIND, overwrite=False)
        robot, simulated = _robot(args, scene, start)
        try:
            camera = _camera(args.camera, robot, simulated, args.realtime)
            desired = _desired(args.desired, robot, simulated)
            mark(out, KIND)
            for name in FILES:
                (out / name).unlink(missing_ok=True)
            (out / "mcap").mkdir(exist_ok=True)
            log = LiveLog(out / "mcap" / "live.mcap", args.image_every)
            summary = {"format_version": FORMAT_VERSION, "command": "live", "camera": args.camera, "robot": args.robot,
                       "controller": args.controller, "desired": args.desired, "rate_hz": args.rate, "dry_run": args.dry_run,
                       "max_speed": list(args.max_speed), "start": None if start is None else [float(x) for x in start]}
            sim_clock = args.camera == "sim"  # simulated camera and robot: simulated time, no waiting
            t0 = time.monotonic()
            try:
                r = run_live(camera, robot, controller, desired, settings, clock=robot.clock if sim_clock else time.monotonic,
                             realtime=not sim_clock, log=log)
            except BaseException as e:
                log.abandon()
                write_json_atomic(out / "summary.json", {**summary, "interrupted": type(e).__name__ + (f": {e}" if isinstance(e, Exception) else "")})
                raise
            final = r.final_state
            summary.update(stop_reason=r.stop_reason, stop_detail=r.stop_detail, steps=len(r.commanded),
                           seconds=round(time.monotonic() - t0, 3), final_pixel_mse=r.pixel_mse[-1] if r.pixel_mse else None,
                           final_translation_error_m=final.translation_error, final_rotation_error_rad=final.rotation_error,
                           mcap="mcap/live.mcap", trajectory="trajectory.npz")
            poses = np.array([p if p is not None else np.full((4, 4), np.nan) for p in r.poses]).reshape(-1, 4, 4)
            np.savez(out / ".trajectory.npz.tmp.npz", time=np.array(r.time), poses=poses,
                     commanded=np.array(r.commanded).reshape(-1, 6), applied=np.array(r.applied).reshape(-1, 6),
                     pixel_mse=np.array(r.pixel_mse))
            (out / ".trajectory.npz.tmp.npz").replace(out / "trajectory.npz")
            log.finish(summary)
            write_json_atomic(out / "summary.json", summary, default=float)
        finally:
            if hasattr(robot, "close"):
                robot.close()
    print(json.dumps({k: summary[k] for k in ("stop_reason", "stop_detail", "steps", "final_pixel_mse")} | {"out": str(out)}, indent=2))
    return 0


def _pair(text: str) -> tuple[float, float]:
    try:
        v, w = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected V,W (m/s, rad/s) like 0.2,0.5, got {text!r}") from None
    if not (v > 0 and w > 0 and math.isfinite(v) and math.isfinite(w)):
        raise argparse.ArgumentTypeError(f"speeds must be finite and > 0, got {text!r}")
    return v, w


def _pose(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 6:
        raise argparse.ArgumentTypeError(f"--start must be x,y,z,φ,θ,ψ (m, rad), got {text!r}")
    return values


def register(subparsers: argparse._SubParsersAction) -> None:
    """Adds ``live``."""
    lv = subparsers.add_parser("live", help="servo a live camera on the simulator or a UR arm (ur_rtde) at a fixed rate, "
                                            "logging MCAP like servo")
    lv.add_argument("--camera", required=True,
                    help="sim (the simulator's rendered view), a device index (0), a video file or a stream URL (OpenCV)")
    lv.add_argument("--robot", default="sim", help="sim (the simulated UR5 or free camera) or ur:HOST (ur_rtde) (default sim)")
    lv.add_argument("--controller",
                    help="pbvs | ibvs (ground truth: --robot sim only) | PATH.onnx | PATH.pt (a policy: any robot); required "
                         "unless --capture-desired")
    lv.add_argument("--desired", default="sim", help="the desired view: an image file, or sim (the simulator's view from "
                                                     "the scene's reference pose; the default)")
    lv.add_argument("--dry-run", action="store_true", help="compute and log the commands, send none")
    lv.add_argument("--max-speed", type=_pair, default=(1.0, math.pi / 2),
                    help="saturation V,W of the camera twist in m/s, rad/s (whole-twist scaling; default 1,1.5708, the loop's)")
    lv.add_argument("--rate", type=float, default=25.0, help="control rate in Hz (default 25: the loop's 40 ms)")
    lv.add_argument("--max-steps", type=int, default=1000, help="step budget (default 1000)")
    lv.add_argument("--lambda", dest="lam", type=float, default=0.25, help="oracle gain λ (default 0.25)")
    lv.add_argument("--realtime", action="store_true", help="play a video-file camera at its frame rate (default: a frame per read)")
    lv.add_argument("--image-every", type=int, default=1, help="log every N-th frame to the MCAP (default 1)")
    sim = lv.add_argument_group("--robot sim")
    sim.add_argument("--scene", default="builtin:coffee", help="the simulated scene, as servo --scene (default builtin:coffee)")
    sim.add_argument("--size", type=int, default=227, help="image side in px (default 227)")
    sim.add_argument("--sim-robot", choices=["ur5", "free"], default="ur5", help="the simulated carrier (default ur5)")
    sim.add_argument("--start", type=_pose, help="start camera pose x,y,z,φ,θ,ψ (default: servo's first start of --seed)")
    sim.add_argument("--seed", type=int, default=1000, help="seed of the start pose, as servo --seed (default 1000)")
    ur = lv.add_argument_group("--robot ur:HOST")
    ur.add_argument("--hand-eye", help="the camera mount: the JSON of fusionservo calibrate-hand-eye (its e_T_c)")
    ur.add_argument("--ur-speed", type=_pair, default=(0.2, 0.5), help="speedL's flange limits V,W (default 0.2,0.5)")
    ur.add_argument("--ur-acceleration", type=float, default=0.25, help="speedL's acceleration in m/s² (default 0.25)")
    lv.add_argument("--capture-desired", metavar="FILE",
                    help="save the camera's current frame as FILE (PNG) for a later --desired FILE, and exit: with the "
                         "arm at the desired pose first, then moved to a start")
    lv.add_argument("--out", help="output folder: summary.json, trajectory.npz, mcap/live.mcap")
    lv.set_defaults(func=_live)
