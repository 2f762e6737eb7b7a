"""Benchmark: steps/s of the vectorized servo environment (one Rust call steps every episode)
against ``gymnasium.vector.SyncVectorEnv`` over single ``fusionservo/Servo-v0`` environments, in
the same run, same scene, same random actions. Target: ≥ 5×.

    python bench/bench_envs.py [--num-envs 16] [--size 64] [--robot ur5] [--steps 300] [--repeat 5]

Both run next-step autoreset with the step budget of 200; the steps include the resets they
trigger (IK on the UR5). Their timings alternate (best of ``--repeat`` each). Beside the
steps/s, the CPU time per step (all threads): on a shared machine its ratio is the steadier
figure, and on two idle cores the steps/s ratio can reach about twice it. ``OMP_NUM_THREADS`` does not matter: Rust's rayon pool uses every core.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import gymnasium as gym
import numpy as np

import fusionservo.envs  # noqa: F401  (registers fusionservo/Servo-v0)
from fusionservo.envs import ENV_ID, ServoVectorEnv
from fusionservo.loop.servo import LoopSettings


def rates(envs, actions: np.ndarray, repeat: int) -> tuple[list[float], list[float]]:
    """Environment steps per second (episodes × vector steps / wall time) of each of ``envs``, best
    of ``repeat``, their timings interleaved (A B A B …) so that a load that comes and goes on a
    shared machine weighs on both alike; and the CPU time of this process per step (µs, all its
    threads, best of ``repeat``), which other jobs on the machine barely change."""
    for env in envs:
        env.reset(seed=0)
        for a in actions[:5]:  # warm-up
            env.step(a)

    def run(env):
        for a in actions:
            env.step(a)

    times, cpu = [[] for _ in envs], [[] for _ in envs]
    for _ in range(repeat):
        for env, t, c in zip(envs, times, cpu):
            t0, c0 = time.perf_counter(), time.process_time()
            run(env)
            t.append(time.perf_counter() - t0)
            c.append(time.process_time() - c0)
    steps = actions.shape[0] * actions.shape[1]
    return [steps / min(t) for t in times], [1e6 * min(c) / steps for c in cpu]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--size", type=int, default=64, help="image side, px (default 64)")
    ap.add_argument("--robot", choices=["ur5", "free"], default="ur5")
    ap.add_argument("--steps", type=int, default=300, help="vector steps per timing (default 300)")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    kw = {"size": args.size, "settings": LoopSettings(robot=args.robot, max_steps=200)}
    vec = ServoVectorEnv(args.num_envs, **kw)
    sync = gym.vector.SyncVectorEnv([lambda: gym.make(ENV_ID, **kw) for _ in range(args.num_envs)])
    rng = np.random.default_rng(0)
    # Slow random twists (≤ 2 cm/s, ≤ 2°/s) keep the camera over the scene for the whole budget.
    high = np.array([0.02] * 3 + [np.radians(2)] * 3)
    actions = rng.uniform(-high, high, (args.steps, args.num_envs, 6))
    (r_vec, r_sync), (c_vec, c_sync) = rates([vec, sync], actions, args.repeat)
    print(json.dumps({"num_envs": args.num_envs, "size": args.size, "robot": args.robot, "cores": os.cpu_count(),
                      "vector_steps_per_s": round(r_vec), "sync_vector_env_steps_per_s": round(r_sync),
                      "ratio": round(r_vec / r_sync, 2), "target_ratio": 5,
                      "vector_cpu_us_per_step": round(c_vec, 1), "sync_vector_env_cpu_us_per_step": round(c_sync, 1),
                      "cpu_ratio": round(c_sync / c_vec, 2)}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
