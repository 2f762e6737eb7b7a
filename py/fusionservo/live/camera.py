"""What the live runner needs of a camera, and OpenCV's cameras: a device index, a video file or a
stream URL through ``cv2.VideoCapture``."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np


class CameraError(RuntimeError):
    """The camera gave no frame: the device is gone, the stream broke or the video file ended."""


@runtime_checkable
class Camera(Protocol):
    """A source of RGB frames."""

    def read(self) -> tuple[np.ndarray, float]:
        """The newest frame, H×W×3 uint8 RGB, and when it was taken (seconds, on the clock the runner
        is given: ``time.monotonic`` for real cameras); :class:`CameraError` when none can come."""


class OpenCVCamera:
    """A ``cv2.VideoCapture`` source. ``spec`` is a device index (``"0"``), a video file or a stream
    URL (``rtsp://…``, ``http://…``). A video file plays at its frame rate (``realtime=True``: a read
    waits for the frame's time and skips the frames it is late for, as a live camera would) or one
    frame per read, as fast as read (``realtime=False``); its timestamps are then the read times."""

    def __init__(self, spec: str, realtime: bool = False, clock=time.monotonic):
        import cv2

        self.spec, self.clock = spec, clock
        source = int(spec) if spec.isdigit() else spec
        self.is_file = not spec.isdigit() and "://" not in spec
        if self.is_file and not Path(spec).is_file():
            raise ValueError(f"camera {spec!r} is neither a device index, a stream URL (scheme://…) nor an existing video file")
        self.capture = cv2.VideoCapture(source)
        if not self.capture.isOpened():
            raise ValueError(f"camera {spec!r} could not be opened by OpenCV (cv2.VideoCapture); expected a device index, "
                             "a readable video file or a stream URL")
        fps = self.capture.get(cv2.CAP_PROP_FPS) if self.is_file else 0.0
        if realtime and self.is_file and not fps > 0:
            raise ValueError(f"video {spec!r} has no frame rate to play at; read it as fast as read (realtime=False)")
        self.period = 1.0 / fps if realtime and self.is_file else None
        self.frames_read = 0
        self._t0: float | None = None

    def read(self) -> tuple[np.ndarray, float]:
        import cv2

        if self.period is not None:
            self._t0 = self.clock() if self._t0 is None else self._t0
            due = self._t0 + self.frames_read * self.period
            now = self.clock()
            if now < due:
                time.sleep(due - now)
            behind = int((self.clock() - self._t0) / self.period) - self.frames_read
            for _ in range(max(behind, 0)):  # a live camera drops what nobody read in time
                self.capture.grab()
                self.frames_read += 1
        ok, bgr = self.capture.read()
        if not ok:
            raise CameraError(f"camera {self.spec!r} gave no frame after {self.frames_read}"
                              f"{' (end of the video)' if self.is_file else ''}")
        self.frames_read += 1
        # A file played in real time: the frame's own time; otherwise when it was read.
        stamp = self.clock() if self.period is None else self._t0 + (self.frames_read - 1) * self.period
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), stamp

    def close(self) -> None:
        """Releases the device or file."""
        self.capture.release()
