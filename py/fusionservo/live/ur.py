"""A Universal Robots arm over ``ur_rtde`` (``pip install fusionservo[ur]``) as a live
:class:`~fusionservo.live.robot.Robot`: the camera twist becomes the flange's twist in the base
frame through the camera mount ``eTc`` (hand-eye, ``fusionservo calibrate-hand-eye``) and the
flange pose, is clamped to the configured speeds and sent with ``speedL``; a watchdog thread
calls ``speedStop`` when no fresh command came within 2 periods, and every failure stops the arm.

Exercised only against a recording stand-in of the ``rtde_control`` / ``rtde_receive`` interface
(``tests/test_live.py``), never on a robot.
"""

from __future__ import annotations

import importlib
import threading
import time
from dataclasses import dataclass

import numpy as np

from .. import geometry as g
from .robot import RobotState


@dataclass(frozen=True)
class URLimits:
    """``speedL``'s limits: the flange's speed ``v_max`` (m/s; CNS clamps its UR5 to 0.2) and
    ``w_max`` (rad/s), whole-twist scaling as in the loop; ``acceleration`` (m/s², ViSP's 0.25) and
    ``deceleration`` of ``speedStop`` (m/s²)."""

    v_max: float = 0.2
    w_max: float = 0.5
    acceleration: float = 0.25
    deceleration: float = 1.0


def flange_twist(camera_twist: np.ndarray, b_T_e: np.ndarray, e_T_c: np.ndarray) -> np.ndarray:
    """The flange's twist (v, ω) in the base frame that moves the camera, mounted at ``e_T_c``
    (camera → flange), with ``camera_twist`` (v, ω in the camera frame), the flange at ``b_T_e``:
    ``ω_b = bRc·ω``, ``v_b = bRc·v − ω_b × (bRe·ᵉt_c)`` (the camera origin's velocity carried to the flange)."""
    twist = np.asarray(camera_twist, float)
    b_R_c = b_T_e[:3, :3] @ e_T_c[:3, :3]
    w = b_R_c @ twist[3:]
    v = b_R_c @ twist[:3] - np.cross(w, b_T_e[:3, :3] @ e_T_c[:3, 3])
    return np.concatenate([v, w])


def pose_of_tcp(tcp: list[float]) -> np.ndarray:
    """``b_T_e`` from ur_rtde's TCP pose ``[x, y, z, rx, ry, rz]`` (metres, rotation vector)."""
    m = np.eye(4)
    m[:3, :3] = g.so3_exp(np.asarray(tcp[3:], float))
    m[:3, 3] = tcp[:3]
    return m


class URRobot:
    """A UR arm at ``host`` carrying the camera at ``e_T_c`` (4×4, camera → flange; the TCP offset
    on the pendant must be zero, so ur_rtde's TCP is the flange), commanded every ``period`` s.
    ``rtde_control`` / ``rtde_receive`` are ur_rtde's modules (imported when not given)."""

    def __init__(self, host: str, e_T_c: np.ndarray, period: float, limits: URLimits = URLimits(),
                 rtde_control=None, rtde_receive=None):
        e_T_c = np.asarray(e_T_c, float)
        if e_T_c.shape != (4, 4) or not np.allclose(e_T_c[:3, :3].T @ e_T_c[:3, :3], np.eye(3), atol=1e-6):
            raise ValueError(f"e_T_c must be a rigid 4×4 transform (camera → flange), got shape {e_T_c.shape}")
        if not (period > 0):
            raise ValueError(f"period must be > 0 s, got {period}")
        try:
            control = rtde_control or importlib.import_module("rtde_control")
            receive = rtde_receive or importlib.import_module("rtde_receive")
        except ImportError as e:
            raise ValueError(f"--robot ur:HOST needs ur_rtde ({e}); install it with pip install 'fusionservo[ur]'") from None
        self.e_T_c, self.period, self.limits = e_T_c, float(period), limits
        self.control = control.RTDEControlInterface(host)
        self.receive = receive.RTDEReceiveInterface(host)
        self._lock = threading.Condition()
        self._last_command: float | None = None  # monotonic time of the last speedL; None once stopped
        self._closed = False
        self.watchdog_stops = 0
        self._watchdog = threading.Thread(target=self._watch, name="ur-watchdog", daemon=True)
        self._watchdog.start()

    def _watch(self) -> None:
        """Calls ``speedStop`` once no command has come for 2 periods since the last one."""
        with self._lock:
            while not self._closed:
                if self._last_command is None:
                    self._lock.wait()
                    continue
                late = self._last_command + 2 * self.period - time.monotonic()
                if late > 0:
                    self._lock.wait(late)
                    continue
                self._stop_locked()
                self.watchdog_stops += 1

    def _stop_locked(self) -> None:
        self._last_command = None
        self.control.speedStop(self.limits.deceleration)

    def send_twist(self, camera_twist: np.ndarray, dt: float) -> None:
        try:
            b_T_e = pose_of_tcp(self.receive.getActualTCPPose())
            twist = g.saturate(flange_twist(camera_twist, b_T_e, self.e_T_c), self.limits.v_max, self.limits.w_max)
            with self._lock:
                if self._closed:
                    raise RuntimeError("the UR driver is closed; it takes no more twists")
                self.control.speedL([float(x) for x in twist], self.limits.acceleration, float(dt))
                self._last_command = time.monotonic()
                self._lock.notify()
        except BaseException:  # any failure, Ctrl-C included, leaves the arm stopped
            self.stop()
            raise

    def stop(self) -> None:
        with self._lock:
            self._stop_locked()
            self._lock.notify()

    def state(self) -> RobotState:
        b_T_e = pose_of_tcp(self.receive.getActualTCPPose())
        return RobotState(pose=b_T_e @ self.e_T_c, joints=np.asarray(self.receive.getActualQ(), float))

    def close(self) -> None:
        """Stops the arm, ends the watchdog and the RTDE script, disconnects."""
        self.stop()
        with self._lock:
            self._closed = True
            self._lock.notify()
        self._watchdog.join()
        self.control.stopScript()
        self.control.disconnect()
        self.receive.disconnect()
