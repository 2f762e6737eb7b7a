"""DAgger for a servoing policy (Ross, Gordon & Bagnell 2011; issue 11's lever against the states
a policy meets only in closed loop): roll the policy out from held-in start poses, keep the
camera poses it visits, label each with the project's label law towards the goal (the expert
that the policy imitates), and fine-tune the policy on those states — with every earlier
round's — mixed with fresh pairs.

The states go to ``RUN/dagger/states_<model digest>_*.npz`` (``desired``, ``current``: ``(N, 4, 4)`` world
poses, written atomically); the fine-tuned network is a new run folder whose ``config.json``
records ``init_run`` and ``fresh_states``, so it resumes, evaluates and exports like any run.
"""

from __future__ import annotations

import io
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from .._io import sha256_file, write_bytes_atomic

#: Start poses of the rollouts: a seed the closed-loop evaluation (seed 1000) never draws.
ROLLOUT_SEED = 2000


def _rollout(policy, scene, poses: np.ndarray, steps: int, every: int, lam: float, antisymmetric: bool,
             threads: int | None) -> np.ndarray:
    """Every ``every``-th camera pose of the closed-loop episodes from ``poses``, concatenated;
    ``policy``: a loaded :class:`~fusionservo.policy.Policy` or its path (imports no torch: a rollout
    process starts in a second, not in torch's 4–11 s)."""
    from ..loop.servo import LoopSettings, PolicyController, iter_episodes
    from ..policy import Policy, load_policy

    net = policy if isinstance(policy, Policy) else load_policy(policy, threads)
    controller = PolicyController(net, "policy", antisymmetric=antisymmetric)
    episodes = iter_episodes(scene, controller, poses, None, lam, LoopSettings(max_steps=steps), None, "dagger")
    # Step 0 is the start, drawn from the sampler already.
    return np.concatenate([r.poses[1::every] for r in episodes])


def collect_states(policy, scene, starts: int = 60, steps: int = 500, seed: int = ROLLOUT_SEED, every: int = 10,
                   spread: str = "dataset", lam: float = 0.25, antisymmetric: bool = True,
                   progress: bool = True, workers: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """``(desired, current)`` ``(N, 4, 4)`` world poses: every ``every``-th camera pose of the policy's
    closed-loop episodes from ``starts`` start poses (``spread`` as ``fusionservo servo``'s scenarios),
    the goal (the scene's reference pose) as desired. ``scene``: one scene, or several on one camera
    and reference pose (a multi-photograph run's): start ``k`` is rolled out on scene ``k mod S``.
    ``workers`` > 1 splits the episodes over that many processes of one network thread each (a
    batch-1 network uses a second core poorly); the states are the same, in the same order."""
    from tqdm import tqdm

    from .. import geometry as g
    from ..loop.servo import start_poses

    for name, v, low in (("starts", starts, 1), ("steps", steps, 1), ("every", every, 1), ("workers", workers, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
            raise ValueError(f"{name} must be an integer ≥ {low}, got {v!r}")
    scenes = [scene] if not isinstance(scene, (list, tuple)) else list(scene)
    poses = g.pose_to_matrix(start_poses(scenes[0], starts, seed, spread))
    # Groups of one scene each, small so that the bar moves and the processes finish together.
    n_groups = max(1, (starts if workers == 1 else min(starts, 4 * workers)) // len(scenes))
    tasks = [(scenes[s], group) for s in range(len(scenes))
             for group in np.array_split(poses[s::len(scenes)], n_groups) if len(group)]
    args = (steps, every, lam, antisymmetric, 1 if workers > 1 else None)
    bar = tqdm(total=starts, desc="rollouts", unit="episode", disable=not progress)
    if workers == 1:
        from ..policy import load_policy

        net, visited = load_policy(policy), []  # loaded once for every group
        for on, group in tasks:
            visited.append(_rollout(net, on, group, *args))
            bar.update(len(group))
    else:
        # Spawned: Rust's thread pool and onnxruntime do not survive a fork.
        pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
        try:
            futures = [pool.submit(_rollout, str(policy), on, group, *args) for on, group in tasks]
            for (_, group), future in zip(tasks, futures):
                n = len(group)
                future.add_done_callback(lambda _f, n=n: bar.update(n))
            visited = [f.result() for f in futures]
        except BrokenProcessPool as e:
            raise RuntimeError("a rollout process died before it returned: a script that calls this with "
                               "workers > 1 must start under `if __name__ == \"__main__\":` (processes are "
                               "spawned and import the script), or pass workers=1") from e
        except BaseException:
            # An interrupt stops the other episodes instead of waiting for them: Python ≥ 3.14 has a
            # public call for it; before, only the executor's own process table reaches them.
            terminate = getattr(pool, "terminate_workers", None)
            if terminate is not None:
                terminate()
            else:
                for process in list(pool._processes.values()):
                    process.terminate()
            raise
        finally:
            pool.shutdown(cancel_futures=True)
    bar.close()
    current = np.concatenate(visited)
    desired = np.broadcast_to(g.pose_to_matrix(scenes[0].reference_pose), current.shape).copy()
    return desired, current


def dagger(run: str | os.PathLike, out: str | os.PathLike, starts: int = 60, steps: int = 500, every: int = 10,
           epochs: int = 3, lr: float = 1e-4, seed: int = 1, scenario: str = "sampled", pairs: int | None = None,
           progress: bool = True, workers: int | None = None) -> Path:
    """One DAgger round on the servo policy of ``run``: rollouts of its best network (exported
    to ONNX) from ``scenario``'s start poses (``sampled``, ``wide``, ``large``), their states added
    to those of earlier rounds (when ``run`` is itself a DAgger round), then a fine-tuning run in
    ``out`` (``epochs`` at constant ``lr``, ``pairs`` fresh pairs per epoch — default the source
    run's — drawn with ``seed``, every visited state besides). ``workers``: rollout processes
    (:func:`collect_states`; ``None``: one per core). Returns the new run."""
    from ..data.dataset import load as load_dataset
    from ..data.fresh_pairs import scenes_like
    from ..loop.servo import STARTS
    from .export import export
    from .run_folder import RunError, read_run
    from .train import train

    if pairs is not None and (isinstance(pairs, bool) or not isinstance(pairs, (int, np.integer)) or pairs < 1):
        raise ValueError(f"pairs must be an integer ≥ 1, got {pairs!r}")
    if scenario not in STARTS:
        raise ValueError(f"scenario must be one of {tuple(STARTS)}, got {scenario!r}")
    run = Path(run)
    meta = read_run(run)
    cfg = meta["config"]
    if cfg["train_source"] != "fresh":
        raise RunError(f"{run} was trained on stored pairs; DAgger adds its states to fresh pairs (the servo preset)")
    policy = export(run, "onnx")  # the run's best network now, not an export older than a resumed training
    # A multi-photograph run rolls out on each of its photographs in turn.
    scene = scenes_like(load_dataset(cfg["data"]).scene(), cfg.get("fresh_scenes"))
    # Keyed by the policy's digest: states rolled out by another network are never reused.
    model = sha256_file(policy)[:12]
    states = run / "dagger" / f"states_{model}_seed{ROLLOUT_SEED}_n{starts}_t{steps}_every{every}_{scenario}.npz"
    if not states.is_file():
        desired, current = collect_states(policy, scene, starts, steps, ROLLOUT_SEED, every, STARTS[scenario],
                                          progress=progress, workers=(os.cpu_count() or 1) if workers is None else workers)
        if cfg.get("fresh_states"):
            # DAgger aggregates: the states of every earlier round stay in the training set.
            with np.load(cfg["fresh_states"]) as f:
                desired, current = np.concatenate([f["desired"], desired]), np.concatenate([f["current"], current])
        states.parent.mkdir(exist_ok=True)
        buf = io.BytesIO()
        np.savez(buf, desired=desired, current=current)
        write_bytes_atomic(states, buf.getvalue())
    # The source run's settings (a run from before a key existed has its default).
    keep = ("data", "preset", "maps", "use_images", "arch", "input_size", "dropout", "batch_size", "weight_decay",
            "train_pairs_per_epoch", "train_source", "fresh_scales", "fresh_scenes", "val_pairs", "eval_pairs", "lam",
            "input_norm", "standardize_labels", "workers", "device", "amp", "channels_last", "deterministic")
    fresh = {} if pairs is None else {"train_pairs_per_epoch": int(pairs)}
    return train({**{k: cfg[k] for k in keep if k in cfg}, **fresh, "out": str(out), "init_run": str(run), "fresh_states": str(states),
                  "epochs": epochs, "lr": lr, "lr_drop_factor": None, "lr_drop_period": None, "patience": None,
                  "seed": seed, "progress": progress, "resume": True})  # a rerun continues a killed fine-tuning
