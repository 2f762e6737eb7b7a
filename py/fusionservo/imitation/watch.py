"""The camera that watches the imitation, and the se(3) network that estimates the held object's
pose from its frames (the closed loop of :func:`.track.track_closed_loop`).

The watcher renders the demonstrations' table-top scene with the manipulated object where the
arm truly holds it (the arm itself is not rendered, as the demonstrations render no hand) through
the demonstrations' depth sensor. It stands where the camera of one demonstration stood: the
network was trained on those three viewpoints only and does not transfer to another (flip-box,
cpu preset, measured: 0.04 m / 0.16 rad from the first demonstration's camera, 0.10 m / 2.0 rad
from the imitating robot's own head camera on the table's −x side).
"""

from __future__ import annotations

import os

import numpy as np

from .. import geometry as g
from ..data.demos import Demonstrations
from ..data.depth_sensor import DepthSensor


class Watcher:
    """Frames of the held object from the camera of demonstration ``view`` of ``demos``.

    Attributes:
        g_wc: ``4×4`` the camera's world pose (that demonstration's ``g_wr·g_rc``).
    """

    def __init__(self, demos: Demonstrations, view: int = 0, seed: int = 0):
        if not 0 <= view < len(demos.demos):
            raise ValueError(f"the watching camera is one of the {len(demos.demos)} demonstrations' (0 … {len(demos.demos) - 1}), "
                             f"got {view}")
        self.demos, self.view, self.seed = demos, view, seed
        self.g_wc = demos.demos[view].g_wc
        self.static = np.asarray(demos.demos[view].object_poses[0, 1:])
        self.sensor = DepthSensor(**demos.meta["sensor"])
        self.moving = next(o["id"] for o in demos.meta["objects"] if o["moving"])

    def frame(self, step: int, g_wo: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(rgb H×W×3 uint8, depth H×W float32 m, NaN lost, the object's mask H×W bool)`` of the
        scene with the object at ``g_wo`` at ``step``."""
        poses = np.concatenate([np.asarray(g_wo, dtype=np.float64)[None], self.static])
        view = self.demos.scene_at(poses, self.g_wc).render_rgbd(self.g_wc)
        return view.rgb, self.sensor.apply(view.depth, view.mask, seed=self.seed, frame=step), view.mask == self.moving


class NetworkEstimator:
    """The se(3) run ``run``'s network as an :data:`.track.Observer`: renders the watcher's frame
    of the object's true pose and returns ``ĝ_wo = g_wc·exp(ξ̂^c)`` (seed 002 eq. 10)."""

    def __init__(self, run: str | os.PathLike, watcher: Watcher):
        from ..se3.train import load_se3_run

        self.meta, self.model = load_se3_run(run)
        self.size = tuple(self.meta["config"]["input_size"])
        self.watcher = watcher

    def estimate(self, rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """``4×4`` the object's world pose estimated from one frame (the mask enters a network with ``inputs="rgbdm"`` only)."""
        import torch

        from ..se3.export import estimator_input

        x = estimator_input(rgb, depth, self.size, mask if self.model.inputs == "rgbdm" else None)
        with torch.no_grad():
            xi = self.model(torch.from_numpy(x)).xi.double().numpy()[0]
        return self.watcher.g_wc @ g.se3_exp(xi)

    def __call__(self, step: int, g_wo: np.ndarray) -> np.ndarray:
        return self.estimate(*self.watcher.frame(step, g_wo))
