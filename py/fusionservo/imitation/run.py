"""``fusionservo imitate``: demonstrations → trajectory learning → the UR5 tracking the nominal.

The output folder (written to a hidden folder renamed into place, under the folder's lock)::

    OUT/summary.json        what ran, the errors, the stop reason (format_version 1)
    OUT/trajectory.npz      nominal (T×4×4), executed object poses (M×4×4), joints (M×6), dt
    OUT/object_pose.png     nominal vs executed object pose per coordinate
    OUT/joints.png          the joint trajectories

``summary.json``: ``source`` ("ground truth" or the se3 run), ``errors.vs_nominal`` (RMS and
maximum position and rotation error of the executed object poses against the nominal ones),
``errors.vs_demonstrations`` (per demonstration, its ground-truth poses against the executed
poses at its aligned hidden steps, over the steps executed), ``errors.nominal_vs_truth`` (only
with a network: the nominal learned from its estimates against the one learned from the ground
truth, step by step), ``final`` (the last executed pose against the nominal's last), ``stop``
(``null`` when every pose was tracked, else the reason), ``tracked`` / ``steps``.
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
from .errors import pose_errors, rms_errors
from .plot import plot_execution
from .sources import ground_truth, network_estimates
from .track import track
from .workcell import Workcell

FORMAT_VERSION = 1
SUMMARY = "summary.json"
COMMAND = "imitate"


def _check_out(out: Path, overwrite: bool) -> None:
    """Refuses a folder that holds anything but an earlier imitation (that one only with ``overwrite``)."""
    if check_replaceable(out, "imitation", overwrite) and not overwrite:
        raise ValueError(f"--out {out} already holds an imitation; pass --overwrite to replace it")


def imitate(demos: str | os.PathLike, out: str | os.PathLike, model: str | os.PathLike | None = None,
            workcell: Workcell | None = None, overwrite: bool = False) -> dict:
    """Learns the nominal object trajectory of the demonstrations in ``demos`` (ground truth, or the
    se3 run ``model``'s estimates) and has the UR5 of ``workcell`` track it; writes ``out``
    (module docstring) and returns its summary."""
    out = Path(out)
    workcell = workcell or Workcell()
    d = load_demos(demos)
    truth = ground_truth(d)
    t0 = time.perf_counter()
    observed = truth if model is None else network_estimates(d, model)
    t_source = time.perf_counter() - t0
    learned = learn_poses(observed)
    t_learn = time.perf_counter() - t0 - t_source
    dt = float(np.mean([len(p) - 1 for p in truth]) / d.meta["fps"] / (len(learned.poses) - 1))
    execution = track(learned.poses, workcell, dt)
    n = len(execution.joints)
    errors: dict = {"vs_nominal": rms_errors(execution.object_poses, learned.poses[:n]) if n else None}
    per_demo = []
    for tau, p in zip(learned.alignment, truth):
        done = tau < n
        per_demo.append(rms_errors(execution.object_poses[tau[done]], p[done]) if done.any() else None)
    errors["vs_demonstrations"] = per_demo
    if model is not None:
        errors["nominal_vs_truth"] = rms_errors(learned.poses, learn_poses(truth).poses)
    final = None
    if n:
        dp, angle = pose_errors(execution.object_poses[-1:], learned.poses[-1:])
        final = {"position_m": float(dp[0]), "rotation_rad": float(angle[0])}
    summary = {"command": COMMAND, "format_version": FORMAT_VERSION, "demos": str(Path(demos)), "task": d.meta["task"],
               "source": "ground truth" if model is None else f"se3 run {model} (open loop)",
               "workcell": {"g_wr": workcell.g_wr.tolist(), "g_rb": workcell.g_rb.tolist(), "g_oe": workcell.g_oe.tolist(),
                            "tracking": workcell.tracking},
               "steps": len(learned.poses), "tracked": n, "dt_s": dt, "stop": execution.stop, "errors": errors, "final": final,
               "seconds": {"estimates": t_source, "learning": t_learn}}
    with output_lock(out):
        clear_leftovers(out)
        _check_out(out, overwrite)
        with staged_folder(out) as tmp:
            np.savez(tmp / "trajectory.npz", nominal=learned.poses, executed=execution.object_poses, joints=execution.joints, dt=dt)
            plot_execution(execution, dt, tmp)
            write_json_atomic(tmp / SUMMARY, summary)
    return summary
