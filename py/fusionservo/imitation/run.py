"""``fusionservo imitate``: demonstrations → trajectory learning → the UR5 tracking the nominal.

The output folder (written to a hidden folder renamed into place, under the folder's lock)::

    OUT/summary.json        what ran, the errors, the stop reason (format_version 2)
    OUT/trajectory.npz      nominal (T×4×4, tracked), learned (T×4×4, before the table support),
                            executed object poses (M×4×4), joints (M×6), times (M, s),
                            dt, and in a closed loop estimates (M×4×4), grasps (M×4×4), used (M bool)
    OUT/episode.mcap        the camera, the object pose and the joints (:mod:`.log`)
    OUT/object_pose.png     nominal vs executed object pose per coordinate
    OUT/joints.png          the joint trajectories

``summary.json``: ``source`` (``"ground truth"``, or the se3 run and which of its estimates),
``loop`` (``"open"`` or ``"closed"``), ``support`` (how many nominal poses were lifted onto the
table and the largest lift, :mod:`.support`; ``null`` without it), ``errors.vs_nominal`` (RMS and maximum position and
rotation error of the executed object poses against the nominal ones, step by step),
``errors.vs_demonstrations`` (per demonstration, its ground-truth poses against the executed
poses at its aligned hidden steps, over the steps executed), and with a model:
``errors.nominal_vs_truth`` (the nominal learned from the estimates against the one learned
from the ground truth, registered in time by the demonstrations' samples:
:func:`.errors.registered_errors`; the two are learned on their own hidden time axes),
``errors.nominal_vs_truth_stepwise`` (the same step by step, unregistered) and
``errors.executed_vs_truth`` (the executed object poses against the ground truth's nominal,
registered: the imitation target's measure); in a closed loop ``errors.estimates`` (the
camera's estimates against the true poses, and how many passed the gate) and ``grasp`` (the
last grasp estimate's error against the true hold);
``final`` (the last executed pose against the nominal's last and, with a model, the ground
truth nominal's last), ``duration_s`` (the nominal's and the executed, longer where steps were
retimed), ``stop`` (``null`` when every pose was tracked, else the reason), ``tracked`` / ``steps``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from .._folders import check_replaceable, clear_leftovers, output_lock
from .._io import staged_folder, write_json_atomic
from ..data.demos import load_demos
from ..trajectory import learn_poses
from .errors import pose_errors, registered_errors, rms_errors
from .log import write_log
from .plot import plot_execution
from .sources import ground_truth, motion_estimates, network_estimates
from .support import rest_on_table
from .track import track, track_closed_loop
from .watch import NetworkEstimator, Watcher
from .workcell import Workcell

FORMAT_VERSION = 2
SUMMARY = "summary.json"
COMMAND = "imitate"
ESTIMATES = ("network", "motion")


def _check_out(out: Path, overwrite: bool) -> None:
    """Refuses a folder that holds anything but an earlier imitation (that one only with ``overwrite``)."""
    if check_replaceable(out, "imitation", overwrite) and not overwrite:
        raise ValueError(f"--out {out} already holds an imitation; pass --overwrite to replace it")


def _final(pose: np.ndarray, reference: np.ndarray) -> dict:
    dp, angle = pose_errors(pose[None], reference[None])
    return {"position_m": float(dp[0]), "rotation_rad": float(angle[0])}


def imitate(demos: str | os.PathLike, out: str | os.PathLike, model: str | os.PathLike | None = None,
            estimates: str = "network", closed_loop: bool = False, watcher: int = 0, workcell: Workcell | None = None,
            support: bool = True, overwrite: bool = False, image_every: int = 1) -> dict:
    """Learns the nominal object trajectory of the demonstrations in ``demos`` and has the UR5 of
    ``workcell`` track it; writes ``out`` (module docstring) and returns its summary.

    Args:
        model: an se3 run; without it the ground-truth object poses are imitated.
        estimates: which of the run's estimates are imitated: ``"network"`` (its network, frame
            by frame) or ``"motion"`` (the accumulated pair motions with their pose graph that
            the run started from: offline, from the whole video).
        closed_loop: correct the grasp during the motion from the network's estimates of the
            held object in the watching camera's frames (:func:`.track.track_closed_loop`).
        watcher: which demonstration's camera watches the imitation (the log's camera, and the
            closed loop's).
        support: lift the nominal where it would put the object into the table (:mod:`.support`).
        image_every: log every ``image_every``-th camera frame.

    Raises:
        ValueError: bad options, demonstrations or run, or an ``out`` that holds something else.
    """
    if estimates not in ESTIMATES:
        raise ValueError(f"estimates must be one of {ESTIMATES}, got {estimates!r}")
    if closed_loop and model is None:
        raise ValueError("a closed loop needs the se3 run (--model) whose network estimates the held object's pose")
    if isinstance(image_every, bool) or not isinstance(image_every, (int, np.integer)) or image_every < 1:
        raise ValueError(f"image_every must be an int ≥ 1, got {image_every!r}")
    out = Path(out)
    d = load_demos(demos)
    workcell = workcell or Workcell()
    if "held_pose" not in workcell.tracking:
        workcell = workcell.holding(d.object_mesh(0).positions)
    camera = Watcher(d, watcher)
    truth = ground_truth(d)
    t0 = time.perf_counter()
    observed = truth if model is None else (network_estimates if estimates == "network" else motion_estimates)(d, model)
    t_source = time.perf_counter() - t0
    learned = learn_poses(observed)
    t_learn = time.perf_counter() - t0 - t_source
    nominal, lift = (rest_on_table(learned.poses, d.object_mesh(0).positions) if support
                     else (learned.poses, np.zeros(len(learned.poses))))
    dt = float(np.mean([len(p) - 1 for p in truth]) / d.meta["fps"] / (len(nominal) - 1))
    if closed_loop:
        execution = track_closed_loop(nominal, NetworkEstimator(model, camera), workcell, dt)
    else:
        execution = track(nominal, workcell, dt)
    n = len(execution.joints)
    errors: dict = {"vs_nominal": rms_errors(execution.object_poses, nominal[:n]) if n else None}
    per_demo = []
    for tau, p in zip(learned.alignment, truth):
        done = tau < n
        per_demo.append(rms_errors(execution.object_poses[tau[done]], p[done]) if done.any() else None)
    errors["vs_demonstrations"] = per_demo
    final = {"vs_nominal": _final(execution.object_poses[-1], nominal[n - 1])} if n else None
    if model is not None:
        reference = learn_poses(truth)
        errors["nominal_vs_truth"] = registered_errors(nominal, learned.alignment, reference.poses, reference.alignment)
        errors["nominal_vs_truth_stepwise"] = rms_errors(nominal, reference.poses)
        errors["executed_vs_truth"] = registered_errors(execution.object_poses, learned.alignment, reference.poses,
                                                        reference.alignment, steps=n) if n else None
        if n:
            final["vs_truth"] = _final(execution.object_poses[-1], reference.poses[-1])
    if execution.estimates is not None and n:
        errors["estimates"] = rms_errors(execution.estimates, execution.object_poses)
        errors["estimates"]["used"] = int(execution.used.sum())
    source = "ground truth" if model is None else f"se3 run {model}: " + (
        "its network's estimates" if estimates == "network" else "its accumulated pair motions")
    summary = {"command": COMMAND, "format_version": FORMAT_VERSION, "demos": str(Path(demos)), "task": d.meta["task"],
               "source": source, "loop": "closed" if closed_loop else "open", "watcher": watcher,
               "workcell": {"g_wr": workcell.g_wr.tolist(), "g_rb": workcell.g_rb.tolist(), "g_oe": workcell.g_oe.tolist(),
                            "grasp_error": workcell.grasp_error.tolist(), "tracking": workcell.tracking},
               "support": {"lifted_steps": int((lift > 1e-9).sum()), "max_lift_m": float(lift.max())} if support else None,
               "steps": len(nominal), "tracked": n, "dt_s": dt, "stop": execution.stop, "errors": errors, "final": final,
               "duration_s": {"nominal": dt * (len(nominal) - 1), "executed": float(execution.times[-1]) if n else 0.0,
                              "retimed_steps": int(np.sum(np.diff(execution.times) > dt * (1 + 1e-9)))},
               "seconds": {"estimates": t_source, "learning": t_learn}}
    if execution.grasps is not None and n:
        summary["grasp"] = _final(execution.grasps[-1], workcell.true_grasp)
    with output_lock(out):
        clear_leftovers(out)
        _check_out(out, overwrite)
        with staged_folder(out) as tmp:
            arrays = {"nominal": nominal, "learned": learned.poses, "executed": execution.object_poses, "joints": execution.joints,
                      "times": execution.times, "dt": dt}
            if execution.estimates is not None:
                arrays.update(estimates=execution.estimates, grasps=execution.grasps, used=execution.used)
            np.savez(tmp / "trajectory.npz", **arrays)
            plot_execution(execution, tmp)
            write_log(tmp / "episode.mcap", execution, camera, workcell, summary, image_every)
            write_json_atomic(tmp / SUMMARY, summary)
    return summary
