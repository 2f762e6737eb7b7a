"""Benchmark: trajectory learning (fusionservo.trajectory.learn) vs "DTW to the first demonstration,
then average" (dtw_average), same run, same data.

    python bench/bench_trajectory.py [--frames 600] [--count 3] [--seed 0] [--demos DIR] [--plot DIR]

Synthetic: ``count`` demonstrations of a known 6-D twist trajectory at 0.7–1.4× speed with a wobble,
a 1–2-sample dwell and noise σ = (0.01 ×3, 0.02 ×3); prints the wall time of each method (the
issue's target: ≤ 10 s for 3 × 600 frames), their ratio, and the RMS error against the truth
(time-consistent and path-only, see fusionservo.trajectory.synthetic) beside the noise-limited
reference (the same model with the true alignment). Flip-box (when ``--demos`` exists): the
ground-truth world-frame object poses ``wTo`` as twist coordinates ``vee(log wTo)`` (principal
branch, |ω| ≤ π: they jump by ≈2π in ω where the box turns through π, which the smoother cannot follow); prints the
learning time and each demonstration's RMS against the nominal at its aligned hidden indices;
then the same poses by ``learn_poses`` (the chart about a reference trajectory): RMS of
``vee(log(g_nom(τ_j)⁻¹·g_j))`` and position (m) / rotation angle (rad) RMS per demonstration.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from fusionservo import geometry as g
from fusionservo import trajectory as tr
from fusionservo.data.demos import load_demos
from fusionservo.trajectory import synthetic as syn

from _timing import best

NOISE = [0.01] * 3 + [0.02] * 3


def rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


def synthetic(frames: int, count: int, seed: int, dynamics: str, plot: Path | None) -> dict:
    data = syn.warped_demonstrations(np.random.default_rng(seed), count, frames, NOISE, dwell=(1, 2))
    T = tr.hidden_length(data.demos)
    t0 = time.perf_counter()
    result = tr.learn(data.demos, dynamics=dynamics)
    t_learn = time.perf_counter() - t0
    t_base = best(lambda: tr.dtw_average(data.demos), 3)
    base = tr.dtw_average(data.demos)
    oracle = tr.fit_aligned(data.demos, [s * (T - 1) for s in data.true_times], T, dynamics=dynamics)
    errors = syn.alignment_errors(result.alignment, data.true_times, T)
    if plot:
        tr.plot_learned(data.demos, result, plot / f"trajectory_synthetic_{dynamics}.png", f"synthetic, {count} demonstrations")
    return {"dynamics": dynamics, "samples": [len(y) for y in data.demos], "T": T, "em_iterations": len(result.log_likelihood),
            "learn_s": t_learn, "dtw_average_s": t_base, "time_ratio": t_learn / t_base,
            "rms_em": syn.nominal_rms(result.nominal, result.alignment, data.true_times),
            "rms_dtw_average": rms(base, syn.truth(data.true_times[0])),
            "rms_true_alignment": rms(oracle.nominal, syn.truth(np.arange(T) / (T - 1))),
            "path_rms_em": syn.path_rms(result.nominal), "path_rms_dtw_average": syn.path_rms(base),
            "path_rms_true_alignment": syn.path_rms(oracle.nominal),
            "alignment_error_max_samples": float(max(e.max() for e in errors)),
            "alignment_error_mean_samples": float(np.mean(np.concatenate(errors)))}


def flip_box(root: Path, plot: Path | None) -> dict:
    demos = load_demos(root)
    xis = [g.se3_log(np.asarray(d.object_poses[:, 0])) for d in demos.demos]
    t0 = time.perf_counter()
    result = tr.learn(xis)
    t_learn = time.perf_counter() - t0
    per_demo = [rms(result.nominal[tau], y) for tau, y in zip(result.alignment, xis)]
    base = tr.dtw_average(xis)
    if plot:
        tr.plot_learned(xis, result, plot / "trajectory_flip_box.png", f"flip-box ground truth ξʷ, {len(xis)} demonstrations")
    return {"task": demos.meta["task"], "samples": [len(y) for y in xis], "T": len(result.nominal), "learn_s": t_learn,
            "em_iterations": len(result.log_likelihood), "rms_nominal_vs_aligned_demo": per_demo,
            "largest_step_in_omega_rad": float(max(np.abs(np.diff(y[:, 3:], axis=0)).max() for y in xis)),
            "observation_noise_std": np.sqrt(result.observation_noise).tolist(),
            "rms_dtw_average_vs_demo0": rms(base, xis[0]), "chart": chart(demos)}


def chart(demos) -> dict:
    poses = [np.asarray(d.object_poses[:, 0]) for d in demos.demos]
    t0 = time.perf_counter()
    result = tr.learn_poses(poses)
    t_learn = time.perf_counter() - t0
    per = []
    for tau, p in zip(result.alignment, poses):
        nominal = result.poses[tau]
        angle = np.linalg.norm(g.so3_log(np.swapaxes(nominal[:, :3, :3], 1, 2) @ p[:, :3, :3]), axis=1)
        per.append({"rms_twist": rms(g.se3_log(np.linalg.inv(nominal) @ p), 0.0),
                    "rms_position_m": float(np.sqrt(np.mean(np.sum((nominal[:, :3, 3] - p[:, :3, 3]) ** 2, 1)))),
                    "rms_rotation_rad": float(np.sqrt(np.mean(angle**2))), "max_rotation_rad": float(angle.max())})
    return {"learn_s": t_learn, "rounds": result.rounds, "em_iterations": len(result.fit.log_likelihood), "per_demo": per}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--count", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--demos", type=Path, default=None, help="a demonstrations folder (fusionservo demos) to learn its ground truth")
    ap.add_argument("--plot", type=Path, default=None, help="folder for the Fig. 5 plots")
    args = ap.parse_args()
    if args.plot:
        args.plot.mkdir(parents=True, exist_ok=True)
    rows = [synthetic(args.frames, args.count, args.seed, d, args.plot) for d in ("composition", "eq16")]
    print(f"{'dynamics':<12}{'samples':>18}{'T':>6}{'iters':>6}{'learn (s)':>11}{'dtw_avg (s)':>12}{'ratio':>8}"
          f"{'RMS EM':>9}{'RMS dtw':>9}{'RMS true τ':>11}{'path EM':>9}{'path dtw':>9}{'align max':>10}")
    for r in rows:
        print(f"{r['dynamics']:<12}{str(r['samples']):>18}{r['T']:>6}{r['em_iterations']:>6}{r['learn_s']:>11.2f}{r['dtw_average_s']:>12.3f}"
              f"{r['time_ratio']:>7.0f}×{r['rms_em']:>9.4f}{r['rms_dtw_average']:>9.4f}{r['rms_true_alignment']:>11.4f}"
              f"{r['path_rms_em']:>9.4f}{r['path_rms_dtw_average']:>9.4f}{r['alignment_error_max_samples']:>10.2f}")
    out = {"cores": os.cpu_count(), "synthetic": rows}
    if args.demos is not None:
        fb = flip_box(args.demos, args.plot)
        print(f"flip-box {fb['samples']} T={fb['T']}: learn {fb['learn_s']:.2f} s ({fb['em_iterations']} iterations), "
              f"RMS nominal vs aligned demonstration {np.round(fb['rms_nominal_vs_aligned_demo'], 4).tolist()}")
        c = fb["chart"]
        print(f"  learn_poses (chart about a reference): {c['learn_s']:.2f} s, {c['rounds']} rounds; per demonstration "
              "RMS twist / position (m) / rotation (rad): "
              + ", ".join(f"{d['rms_twist']:.4f} / {d['rms_position_m']:.4f} / {d['rms_rotation_rad']:.4f}" for d in c["per_demo"]))
        out["flip_box"] = fb
    print(json.dumps(out))


if __name__ == "__main__":
    main()
