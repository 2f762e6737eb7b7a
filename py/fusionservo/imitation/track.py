"""The UR5 tracking an object's nominal world trajectory while it holds the object (seed 002 §VII.D),
open loop (the object's pose follows from the joints and the assumed grasp) or closed loop (a
camera's pose estimates of the held object correct the grasp the targets are computed with)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .. import _core
from .. import geometry as g
from .errors import pose_errors
from .workcell import Workcell

#: ``observe(step, g_wo) → ĝ_wo``: an estimate of the held object's world pose from the frame a
#: camera takes of it at ``step``, where it truly stands at ``g_wo`` (the renderer needs it).
Observer = Callable[[int, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Execution:
    """What the arm executed.

    Attributes:
        joints: ``M×6`` joint positions (rad) of the poses tracked, ``M ≤ N``.
        times: ``M`` when each was reached (s): ``dt`` apart, more where a step was retimed.
        object_poses: ``M×4×4`` the held object's true world pose at each (forward kinematics, true grasp).
        targets: ``N×4×4`` the object's nominal world poses asked for.
        stop: why the motion ends before the last pose (``None``: every pose tracked).
        estimates: closed loop only, ``M×4×4`` the camera's estimate of the object's pose at each.
        grasps: closed loop only, ``M×4×4`` the grasp the targets of the next step used.
        used: closed loop only, ``M`` whether each estimate passed the gate and counted.
    """

    joints: np.ndarray
    times: np.ndarray
    object_poses: np.ndarray
    targets: np.ndarray
    stop: str | None
    estimates: np.ndarray | None = None
    grasps: np.ndarray | None = None
    used: np.ndarray | None = None

    @property
    def complete(self) -> bool:
        return self.stop is None


def _check_poses(g_wo: np.ndarray) -> np.ndarray:
    g_wo = np.asarray(g_wo, dtype=np.float64)
    if g_wo.ndim != 3 or g_wo.shape[1:] != (4, 4) or len(g_wo) == 0:
        raise ValueError(f"g_wo must be N×4×4 object poses with N ≥ 1, got shape {g_wo.shape}")
    return g_wo


def _forward(joints: np.ndarray) -> np.ndarray:
    return _core.ur5_forward(joints).reshape(-1, 4, 4) if len(joints) else np.zeros((0, 4, 4))


def track(g_wo: np.ndarray, workcell: Workcell | None = None, dt: float = 1 / 30) -> Execution:
    """Tracks the object's world poses ``g_wo`` ``N×4×4`` (``dt`` s apart) with the UR5 of ``workcell``, open loop.

    The first pose is reached by IK (the collision-free solutions, best manipulability first, each
    followed until one tracks every pose), every next one by damped-least-squares steps from the
    last; a pose the flange misses by more than the tolerance (default 2 mm, 0.5°), a joint faster
    than π rad/s (unless the workcell retimes such steps, its default), a manipulability below
    1e-3, a collision or a joint range that cannot hold the path ends the motion there with the
    reason in :attr:`Execution.stop`; nothing after it runs.

    Raises:
        ValueError: ``g_wo`` is not ``N×4×4`` finite rigid transforms or a setting is invalid.
    """
    workcell = workcell or Workcell()
    g_wo = _check_poses(g_wo)
    targets = workcell.flange_targets(g_wo)
    out = _core.ur5_track(np.ascontiguousarray(targets.reshape(-1, 16)), {**workcell.tracking, "dt": float(dt)})
    joints = np.asarray(out["joints"])
    return Execution(joints, np.asarray(out["times"]), workcell.object_poses(_forward(joints)), g_wo, out["stop"])


def track_closed_loop(g_wo: np.ndarray, observe: Observer, workcell: Workcell | None = None, dt: float = 1 / 30,
                      warmup: int = 30, gate: tuple[float, float] = (0.05, 0.2)) -> Execution:
    """Tracks ``g_wo`` as :func:`track` does, correcting the grasp from a camera as it goes.

    The start is the open-loop plan's (its IK solution and 2π shifts, with the assumed grasp).
    Then at every step the camera's estimate ``ĝ_wo`` of where the object stands gives a measured
    grasp ``ĝ_wo⁻¹·g_wb·g_bf(q)``; the grasp the next target ``g_wb⁻¹·g_wo(t+1)·ĝ_oe`` is computed
    with is the assumed one for the first ``warmup`` steps, then the chordal mean
    (:func:`fusionservo.geometry.chordal_mean`) of every grasp measured so far, since the hold is rigid: a constant grasp
    error is removed as the estimates' errors average out, and no single frame's error reaches
    the arm whole. A measured grasp farther than ``gate`` (metres, radians) from the assumed one
    is discarded: a hold cannot be that far off, the estimate is (the flip-box network of the
    cpu preset is up to 1.7 rad off on frames 4 cm from those it was trained on).
    :attr:`Execution.used` says which frames counted. Steps are checked like :func:`track`'s and
    the first failed check ends the motion with its reason.

    Raises:
        ValueError: as :func:`track`, ``warmup < 0``, or the observer returns something other
            than a finite 4×4 pose.
    """
    if isinstance(warmup, bool) or not isinstance(warmup, (int, np.integer)) or warmup < 0:
        raise ValueError(f"warmup must be an int ≥ 0, got {warmup!r}")
    if len(gate) != 2 or not all(np.isfinite(x) and x > 0 for x in gate):
        raise ValueError(f"gate must be (metres, radians), both finite and > 0, got {gate!r}")
    workcell = workcell or Workcell()
    g_wo = _check_poses(g_wo)
    settings = {**workcell.tracking, "dt": float(dt)}
    opening = track(g_wo, workcell, dt)  # the open loop's start: its IK solution and the 2π shifts that fit its whole path
    if len(opening.joints) == 0:
        empty = np.zeros((0, 4, 4))
        return Execution(np.zeros((0, 6)), np.zeros(0), empty, g_wo, opening.stop, empty, empty, np.zeros(0, bool))
    q = opening.joints[0]
    joints, times, estimates, grasps, measured, used = [q], [0.0], [], [], [], []
    stop = None
    for t in range(len(g_wo)):
        flange = _forward(q[None])[0]
        estimate = np.asarray(observe(t, workcell.object_poses(flange[None])[0]), dtype=np.float64)
        if estimate.shape != (4, 4) or not np.isfinite(estimate).all():
            raise ValueError(f"the observer must return a finite 4×4 object pose, got shape {estimate.shape} at step {t}")
        estimates.append(estimate)
        grasp = np.linalg.inv(estimate) @ workcell.g_wb @ flange
        dp, angle = pose_errors(grasp[None], workcell.g_oe[None])
        used.append(bool(dp[0] <= gate[0] and angle[0] <= gate[1]))
        if used[-1]:
            measured.append(grasp)
        grasps.append(g.chordal_mean(np.stack(measured)) if len(measured) > warmup else workcell.g_oe)
        if t + 1 == len(g_wo):
            break
        target = workcell.flange_targets(g_wo[t + 1 : t + 2], grasps[-1])[0]
        out = _core.ur5_track(np.stack([flange, target]).reshape(-1, 16), settings, start=q, start_index=t)
        if out["stop"] is not None:
            stop = out["stop"]
            break
        q = np.asarray(out["joints"][1])
        joints.append(q)
        times.append(times[-1] + float(out["times"][1]))
    joints = np.stack(joints)
    return Execution(joints, np.asarray(times), workcell.object_poses(_forward(joints)), g_wo, stop,
                     np.stack(estimates[: len(joints)]), np.stack(grasps[: len(joints)]), np.array(used[: len(joints)]))
