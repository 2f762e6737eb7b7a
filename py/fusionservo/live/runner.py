"""The live loop: read a frame, ask the controller, saturate, send, log — at a fixed rate — until
convergence or a stop. Stops: ``converged`` (the loop's rule: the last sent twist's norm below
``converge_twist`` and the frame's pixel MSE below ``converge_pixel_mse``), ``max_steps``,
``stale_frame`` (the frame is more than 2 periods old), ``camera_lost`` (no frame: device gone, end
of the video), ``invalid_command`` (the controller raised, or gave a non-finite twist or one beyond
±100), and the robot's own stops (the simulator's ``joint_limit``, ``collision``, ``singularity``,
``lost_view``). Whatever ends the run — these, an exception, Ctrl-C — the robot is stopped."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .. import _core
from .. import geometry as g
from .camera import Camera, CameraError
from .log import LiveLog
from .robot import Robot, RobotState

_DEFAULTS = _core.loop_defaults()
#: Largest accepted twist component, as the loop's command check.
COMMAND_LIMIT = 100.0


@dataclass(frozen=True)
class LiveSettings:
    """Control ``rate`` (Hz), the saturation (``v_max`` m/s, ``w_max`` rad/s: whole-twist scaling),
    the step budget, the convergence rule (the loop's defaults), ``dry_run`` (compute and log
    commands, send none) and the log's ``image_every``."""

    rate: float = 1.0 / _DEFAULTS["dt"]
    v_max: float = _DEFAULTS["v_max"]
    w_max: float = _DEFAULTS["w_max"]
    max_steps: int = _DEFAULTS["max_steps"]
    converge_twist: float = _DEFAULTS["converge_twist"]
    converge_pixel_mse: float = _DEFAULTS["converge_pixel_mse"]
    dry_run: bool = False
    image_every: int = 1

    def __post_init__(self) -> None:
        for name in ("rate", "v_max", "w_max"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} must be finite and > 0, got {getattr(self, name)}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be ≥ 1, got {self.max_steps}")

    @property
    def period(self) -> float:
        """The control period, s."""
        return 1.0 / self.rate


@dataclass
class LiveResult:
    """A live run: why it stopped, and per control step k the frame's time, the camera pose
    (where known), the commanded and the saturated twist (sent unless a dry run) and pixel MSE."""

    stop_reason: str
    stop_detail: str
    time: list[float] = field(default_factory=list)
    poses: list[np.ndarray | None] = field(default_factory=list)
    commanded: list[np.ndarray] = field(default_factory=list)
    applied: list[np.ndarray] = field(default_factory=list)
    pixel_mse: list[float] = field(default_factory=list)
    final_state: RobotState | None = None


def pixel_mse(desired: np.ndarray, current: np.ndarray) -> float:
    """Seed 000 eq. 7 on the 0–255 scale over every channel (``fusionservo_sim::episode::pixel_mse``)."""
    d = desired.astype(np.int64) - current.astype(np.int64)
    return float(np.sum(d * d)) / max(d.size, 1)


def check_twist(twist) -> np.ndarray:
    """``twist`` as 6 finite float64 within ±:data:`COMMAND_LIMIT`, or ``ValueError`` saying what it was."""
    t = np.asarray(twist, dtype=float).reshape(-1)
    if t.shape != (6,):
        raise ValueError(f"the controller must return a camera twist of 6 numbers, got shape {np.shape(twist)}")
    if not np.all(np.isfinite(t)) or np.any(np.abs(t) > COMMAND_LIMIT):
        raise ValueError(f"the controller's twist {t.tolist()} is not finite or exceeds ±{COMMAND_LIMIT}")
    return t


def run_live(camera: Camera, robot: Robot, controller: Callable[[np.ndarray, np.ndarray, RobotState], np.ndarray],
             desired: np.ndarray, settings: LiveSettings = LiveSettings(), clock: Callable[[], float] = time.monotonic,
             realtime: bool = True, log: LiveLog | None = None) -> LiveResult:
    """Servoes with ``camera`` and ``robot`` towards the ``desired`` view (H×W×3 uint8 RGB, the
    camera's size). ``controller(current, desired, state)`` gives the camera twist; ``clock`` is the
    clock of the camera's timestamps; ``realtime`` holds the rate by sleeping (a simulated camera
    and robot need not wait). The robot is stopped however the run ends."""
    desired = np.asarray(desired)
    if desired.dtype != np.uint8 or desired.ndim != 3 or desired.shape[2] != 3:
        raise ValueError(f"the desired image must be H×W×3 uint8 RGB, got {desired.dtype} of shape {desired.shape}")
    period, result = settings.period, LiveResult("", "")
    sent: np.ndarray | None = None
    tick, t0 = clock(), None
    try:
        for step in range(settings.max_steps + 1):
            try:
                frame, stamp = camera.read()
            except CameraError as e:
                result.stop_reason, result.stop_detail = ("camera_lost", str(e))
                break
            now = clock()
            t0 = stamp if t0 is None else t0
            if now - stamp > 2 * period:
                result.stop_reason, result.stop_detail = ("stale_frame", f"the frame is {now - stamp:.3f} s old, more than 2 periods ({2 * period:.3f} s)")
                break
            if frame.shape != desired.shape:
                raise ValueError(f"the camera gives {frame.shape[1]}×{frame.shape[0]} frames, the desired image is "
                                 f"{desired.shape[1]}×{desired.shape[0]}; expected the same size")
            state = robot.state()
            if state.stop_reason is not None:  # the simulator's safety stops and its convergence
                result.stop_reason, result.stop_detail = (state.stop_reason, state.stop_detail)
                break
            mse = pixel_mse(desired, frame)
            if sent is not None and np.linalg.norm(sent) < settings.converge_twist and mse < settings.converge_pixel_mse:
                result.stop_reason, result.stop_detail = ("converged", "")
                break
            if step == settings.max_steps:
                result.stop_reason, result.stop_detail = ("max_steps", "")
                break
            try:
                commanded = check_twist(controller(frame, desired, state))
            except Exception as e:
                result.stop_reason, result.stop_detail = ("invalid_command", f"{type(e).__name__}: {e}")
                break
            applied = g.saturate(commanded, settings.v_max, settings.w_max)
            if not settings.dry_run:
                robot.send_twist(applied, period)
                sent = applied
            if log is not None:
                log.step(step, stamp - t0, frame, commanded, applied if not settings.dry_run else np.zeros(6), state)
            for column, value in ((result.time, stamp - t0), (result.poses, state.pose), (result.commanded, commanded),
                                  (result.applied, applied), (result.pixel_mse, mse)):
                column.append(value)
            if realtime:
                tick += period
                time.sleep(max(0.0, tick - clock()))
    finally:
        robot.stop()
    result.final_state = robot.state()
    return result
