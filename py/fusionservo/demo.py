"""``fusionservo demo``: the whole pipeline on one photograph, one report folder.

1. the label-law check on the Rust loop's free-flying camera (seed 000 Alg. 3 as printed
   diverges, the corrected law converges like PBVS);
2. ``generate``: 600 views of the scene (default ``builtin:coffee``) at 227×227 (seed 000 §3);
3. ``maps``: SURF point maps of every image;
4. ``train``: the no-fusion and the SURF-fusion policy, the ``servo`` preset (fresh pose pairs
   rendered on the fly, ``resnet18-quarter``) cut to the budget's ``train`` keys, then one DAgger
   round each (:mod:`fusionservo.learn.dagger`, the budget's ``dagger`` keys);
5. ``evaluate``: the offline per-channel MSE tables (seed 000 Table 2 units) on test pairs;
6. ``export``: both networks to ONNX;
7. ``servo``: closed-loop episodes on the UR5 from held-out starts and from seed 000's online
   scenario: PBVS (ground truth), photometric servoing alone, both policies alone (antisymmetric,
   see :class:`fusionservo.loop.servo.PolicyController`), and coarse-to-fine (the no-fusion
   policy, then photometric servoing), each scenario with the step budget it needs (seed 000's
   online displacement takes λ = 0.25 about 560 steps of 0.04 s to 1 mm / 0.1°);
8. ``REPORT/episode.gif``: the coarse-to-fine episode from the first held-out start, desired |
   current | difference (the picture on the README's first screen);
9. seed 002 on the flipping box (``REPORT/seed002/``): its three demonstrations at the pose
   network's input size (64×144, 623 frames), the pose network trained self-supervised for the
   budget's few epochs (far from the 30 of the ``cpu`` preset: it shows the pipeline, not the
   accuracy) and evaluated against the ground truth, then the UR5 imitating the nominal object
   trajectory learned from the ground-truth poses and from the network's estimates;
10. ``REPORT/index.md`` with every table and figure.

The default budget fits ≈ 15 minutes on a 2-core machine; ``quick=True`` shrinks every stage
to seconds (for tests), and the numbers it prints are then meaningless beyond "it runs".
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._folders import check_replaceable, mark, output_lock
from ._io import write_json_atomic
from .loop.scenarios import SEED000_ONLINE


@dataclass(frozen=True)
class DemoBudget:
    """How big each stage of the demo is: the ``servo`` preset cut to ``train`` (said in the report)."""

    n_images: int = 600
    size: int = 227
    train: tuple = (("epochs", 4), ("train_pairs_per_epoch", 4000), ("lr_drop_period", 3), ("val_pairs", 200),
                    ("eval_pairs", 1000))
    dagger: tuple = (("starts", 20), ("steps", 200), ("every", 4), ("epochs", 1), ("pairs", 2000))
    episodes: int = 10
    max_steps: int = 500
    #: Seed 000's online start is 0.198 m / 0.502 rad away: PBVS's exp(−λt) needs ≈ 560 steps to 1 mm / 0.1°.
    online_max_steps: int = 1000
    #: Seed 002's demonstrations (H, W; frames over the three, None: the seed's 623; their rate) and pose network keys.
    seed002_size: tuple = (64, 144)
    seed002_frames: int | None = None
    seed002_fps: float = 30.0
    seed002_train: tuple = (("epochs", 4),)


QUICK = DemoBudget(n_images=12, size=48, train=(("epochs", 1), ("train_pairs_per_epoch", 32), ("val_pairs", 16),
                                               ("eval_pairs", 32), ("input_size", 32), ("batch_size", 8), ("norm_pairs", 16)),
                   dagger=(("starts", 2), ("steps", 6), ("every", 2), ("epochs", 1), ("pairs", 16)), episodes=2, max_steps=15, online_max_steps=20,
                   seed002_size=(32, 64), seed002_frames=150, seed002_fps=5.0,  # 10 s per flip: joint speeds within limits
                   seed002_train=(("epochs", 1), ("input_size", [32, 64]), ("width", 4), ("levels", 2), ("hidden", 16),
                                  ("pairs_per_epoch", 12), ("batch_size", 6), ("init_steps", 20)))


#: The laws of the label-law check, by loop controller name.
LAWS = ("pbvs", "label", "label-printed")


def _plot_free_camera(runs: dict, lam: float, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    # PBVS and the label law have the same error norms: dashes keep both lines visible.
    styles = {"pbvs": dict(ls="--", lw=2.5), "label": dict(ls="-", lw=1.2)}
    for law, r in runs.items():
        style = styles.get(law, {})
        axes[0].semilogy(r.time, r.translation_error, label=f"{law} (λ={lam})", **style)
        axes[1].semilogy(r.time, np.maximum(r.rotation_error, 1e-16), label=f"{law} (λ={lam})", **style)
    axes[0].set(xlabel="time (s)", ylabel="translation error (m)", title="‖t‖ of cTc*")
    axes[1].set(xlabel="time (s)", ylabel="rotation error (rad)", title="θ of cRc*")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle(f"Free-flying camera, {SEED000_ONLINE.source}")
    fig.savefig(out / "label_law.png", dpi=110)
    plt.close(fig)
    return ["label_law.png"]


def label_law_check(out: Path, lam: float = 0.25, dt: float = 0.04, duration: float = 30.0, scene=None) -> dict:
    """Stage 1: the free camera of the Rust loop under PBVS, the corrected label law and the law as
    printed, from seed 000's online displacement applied to ``scene`` (default ``builtin:coffee``).
    An episode stops as ``diverged`` once its translation error exceeds 10× the initial one."""
    from .data.scene import Scene
    from .loop.scenarios import relative_start
    from .loop.servo import LoopSettings, run_episodes

    if not (dt > 0 and duration >= dt):
        raise ValueError(f"need dt > 0 and duration ≥ dt, got dt={dt}, duration={duration}")
    scene = scene or Scene.load()
    start = relative_start(SEED000_ONLINE, scene.reference_pose)
    settings = LoopSettings(robot="free", dt=dt, max_steps=int(round(duration / dt)), converge_twist=0.0, diverge_factor=10.0)
    runs = {law: run_episodes(scene, law, start[None], lam=lam, settings=settings)[0] for law in LAWS}
    every = max(1, int(round(5.0 / dt)))
    return {
        "runs": [{"law": law, "lambda": lam, "dt": dt, "steps": int(len(r.time) - 1), "stop_reason": r.stop_reason,
                  "initial_translation_error_m": float(r.translation_error[0]),
                  "initial_rotation_error_rad": float(r.rotation_error[0]),
                  "final_translation_error_m": float(r.translation_error[-1]),
                  "final_rotation_error_rad": float(r.rotation_error[-1]),
                  # Distance travelled by the camera centre: PBVS's straight line is the shortest.
                  "path_length_m": float(np.linalg.norm(np.diff(r.poses[:, :3, 3], axis=0), axis=1).sum())}
                 for law, r in runs.items()],
        "error_decay": {law: [{"t_s": float(r.time[i]), "translation_m": float(r.translation_error[i]),
                               "rotation_rad": float(r.rotation_error[i])} for i in range(0, len(r.time), every)]
                        for law, r in runs.items()},
        "figures": _plot_free_camera(runs, lam, out),
    }


def episode_gif(scene, result, path: Path, frames: int = 12, tile: int = 128) -> str:
    """Writes ``path`` (a looping GIF): per frame the desired view, the current view and their
    absolute difference, at ``frames`` evenly spaced steps of the episode ``result`` (re-rendered
    from its poses); returns the file name."""
    from PIL import Image, ImageDraw

    steps = np.unique(np.linspace(0, len(result.time) - 1, frames).round().astype(int))
    views = scene.render(result.poses[steps])
    desired = result.desired_image.astype(np.int16)
    images = []
    for k, view in zip(steps, views):
        diff = np.abs(view.astype(np.int16) - desired).astype(np.uint8)
        strip = np.concatenate([result.desired_image, view, diff], axis=1)
        h, w = view.shape[:2]
        im = Image.fromarray(strip).resize((3 * tile, max(1, round(tile * h / w))), Image.Resampling.BILINEAR)
        draw = ImageDraw.Draw(im)
        for i, label in enumerate(("desired", f"current, t = {result.time[k]:.1f} s", "|desired - current|")):
            draw.text((i * tile + 3, 2), label, fill=(255, 255, 255), stroke_width=1, stroke_fill=(0, 0, 0))
        images.append(im.quantize(colors=128, method=Image.Quantize.MEDIANCUT))
    # Hold the last frame: the converged view is the point of the picture.
    durations = [250] * (len(images) - 1) + [1500]
    images[0].save(path, save_all=True, append_images=images[1:], duration=durations, loop=0, optimize=True)
    return path.name


def _stage(name: str, log: list, fn, *args, **kw):
    t0 = time.perf_counter()
    print(f"[demo] {name} …", flush=True)
    result = fn(*args, **kw)
    log.append({"stage": name, "seconds": round(time.perf_counter() - t0, 1)})
    print(f"[demo] {name}: {log[-1]['seconds']} s", flush=True)
    return result


def _table(rows: list[list], header: list[str]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def run_demo(out: str | os.PathLike = "runs/demo", quick: bool = False, progress: bool = True,
             scene: str = "builtin:coffee") -> dict:
    """Runs the pipeline on ``scene`` (``builtin:NAME`` or an image file) into the report folder
    ``out`` (new, empty or a demo report; locked against a second writer while the demo runs);
    returns (and writes) ``summary.json``."""
    from .data.dataset import generate
    from .data.scene import Scene
    from .learn.dagger import dagger
    from .learn.evaluate import evaluate
    from .learn.export import export
    from .learn.train import train
    from .loop.coarse_to_fine import CoarseToFine
    from .loop.photometric import PhotometricServo
    from .loop.servo import LoopSettings, PolicyController, run_episodes, run_servo, start_poses
    from .maps import MapSpec, compute_maps
    from .policy import load_policy

    budget = QUICK if quick else DemoBudget()
    out = Path(out)
    the_scene = Scene.load(scene, budget.size)
    with output_lock(out):
        check_replaceable(out, "demo report", overwrite=False)
        mark(out, "demo report")
        log: list[dict] = []
        law = _stage("label-law check (free camera)", log, label_law_check, out, duration=2.0 if quick else 30.0,
                     scene=the_scene)
        ds = _stage("generate", log, generate, out / "data", the_scene, n=budget.n_images, seed=0, progress=progress)
        _stage("maps surf", log, compute_maps, ds, MapSpec("surf"), progress=progress)
        models, offline = {}, {}
        for name, maps in (("no-fusion", []), ("surf", ["surf"])):
            cfg = {"data": str(ds.root), "out": str(out / "runs" / name), "preset": "servo", "maps": maps, "seed": 0,
                   "progress": progress, "resume": True, **dict(budget.train)}  # a rerun continues a killed training
            run = _stage(f"train {name}", log, train, cfg)
            run = _stage(f"dagger {name}", log, dagger, run, out / "runs" / f"{name}-dagger", progress=progress,
                         **dict(budget.dagger))
            offline[name] = _stage(f"evaluate {name}", log, evaluate, run, "test", progress=progress)
            models[name] = _stage(f"export {name}", log, export, run, "onnx")
        policies = {n: PolicyController(load_policy(models[n]), f"policy-{n}", antisymmetric=True) for n in models}
        photometric = PhotometricServo.for_scene(the_scene)
        controllers = ["pbvs", photometric, *policies.values(),
                       CoarseToFine(policies["no-fusion"], photometric, name="coarse-to-fine")]
        settings = LoopSettings(max_steps=budget.max_steps)
        online = LoopSettings(max_steps=budget.online_max_steps)
        servo_runs = {
            "sampled": _stage("servo sampled starts", log, run_servo, the_scene, controllers, out / "servo-sampled",
                              episodes=budget.episodes, seed=1000, settings=settings, progress=progress),
            "seed000-online": _stage("servo seed 000 online", log, run_servo, the_scene, controllers, out / "servo-online",
                                     scenario="seed000-online", settings=online, progress=progress),
        }
        for key, s in (("sampled", settings), ("seed000-online", online)):
            servo_runs[key]["budget"] = {"max_steps": s.max_steps, "dt": s.dt}
        (first,) = _stage("episode picture", log, run_episodes, the_scene, controllers[-1], start_poses(the_scene, 1, 1000),
                          settings=settings)
        gif = episode_gif(the_scene, first, out / "episode.gif")
        seed002 = _seed002(out / "seed002", budget, log, progress)
        summary = {"scene": scene, "budget": {k: (dict(v) if k in ("train", "dagger") else v)
                                              for k, v in budget.__dict__.items()},
                   "quick": quick, "training": "the servo preset (learn.config) with the budget's train keys overriding "
                                               "it, then one DAgger round with the budget's dagger keys",
                   "label_law": law, "dataset": str(ds.root), "offline": offline,
                   "servo": {k: v["aggregate"] for k, v in servo_runs.items()},
                   "servo_budget": {k: v["budget"] for k, v in servo_runs.items()}, "picture": gif, "seed002": seed002,
                   "stages": log}
        write_json_atomic(out / "summary.json", summary, default=float)
        _write_index(out, summary, servo_runs)
        return summary


def _seed002(out: Path, budget: DemoBudget, log: list, progress: bool) -> dict:
    """Seed 002 on the flipping box: demonstrations → pose network → its errors → imitation by the
    UR5 of the nominal trajectory learned from the ground truth, from the network and from the
    accumulated pair motions the network started from."""
    from .data.demos import DemoSettings, generate_demos
    from .imitation import imitate
    from .se3.evaluate import evaluate_se3
    from .se3.train import train_se3

    demos = _stage("seed 002 demonstrations", log, generate_demos, out / "demos", "flip-box",
                   DemoSettings(size=tuple(budget.seed002_size), fps=budget.seed002_fps,
                                                                     frames=budget.seed002_frames), progress=progress)
    run = _stage("seed 002 pose network", log, train_se3, {"demos": str(demos.root), "out": str(out / "se3"), "resume": True,
                                                           "progress": progress, **dict(budget.seed002_train)})
    metrics = _stage("seed 002 evaluate", log, evaluate_se3, run)
    # The demo owns its report folder: a rerun replaces its imitations.
    sources = {"truth": {}, "network": {"model": run}, "motion": {"model": run, "estimates": "motion"}}
    imitations = {source: _stage(f"seed 002 imitation ({source})", log, imitate, demos.root, out / f"imitation-{source}",
                                 overwrite=True, **kw) for source, kw in sources.items()}
    return {"task": "flip-box", "frames": [d.info["frames"] for d in demos.demos], "size": list(budget.seed002_size),
            "train": dict(budget.seed002_train), "pose": {k: metrics[k] for k in ("e_pos_m", "e_ori_rad", "aligned_e_pos_m",
                                                                                   "aligned_e_ori_rad")},
            "accumulated": {k: metrics["accumulated_motion"][k] for k in ("e_pos_m", "e_ori_rad")},
            "imitation": {k: {"stop": v["stop"], "tracked": v["tracked"], "steps": v["steps"], "errors": v["errors"],
                              "final": v["final"]} for k, v in imitations.items()}}


def _seed002_lines(s: dict) -> list[str]:
    p = s["pose"]
    rows = []
    for source, m in s["imitation"].items():
        vs = m["errors"]["vs_nominal"] or {"position_m": float("nan"), "rotation_rad": float("nan")}
        demos = [d for d in m["errors"]["vs_demonstrations"] if d]
        worst = max(demos, key=lambda d: d["position_m"]) if demos else {"position_m": float("nan"), "rotation_rad": float("nan")}
        extra = m["errors"].get("nominal_vs_truth")
        rows.append([source, f"{m['tracked']}/{m['steps']}", m["stop"] or "—", f"{vs['position_m'] * 1e3:.2f} mm, {vs['rotation_rad']:.4f} rad",
                     f"{worst['position_m'] * 1e3:.1f} mm, {worst['rotation_rad']:.3f} rad",
                     f"{extra['position_m'] * 1e3:.1f} mm, {extra['rotation_rad']:.3f} rad" if extra else "—"])
    return ["## Seed 002: the flipping box", "",
            f"Three demonstrations ({', '.join(map(str, s['frames']))} frames at {s['size'][0]}×{s['size'][1]}), the pose "
            f"network trained self-supervised with {', '.join(f'{k} = {v}' for k, v in s['train'].items())} (the `cpu` preset "
            "trains 30 epochs; what it reaches is in the demonstrations guide). Its errors "
            f"against the ground truth: E_pos {p['e_pos_m']:.3f} m, E_ori {p['e_ori_rad']:.2f} rad (after the best constant "
            f"offset {p['aligned_e_pos_m']:.3f} m, {p['aligned_e_ori_rad']:.2f} rad; seed 002 Table I: 0.0749 m, 0.212 rad).", "",
            "The UR5, on a new base pose, holds the box and tracks the nominal object trajectory learned (trajectory "
            "learning, seed 002 §VI) from the ground-truth poses, from the network's estimates or from the accumulated pair "
            f"motions the network started from (no labels; E_pos {s['accumulated']['e_pos_m']:.3f} m, E_ori "
            f"{s['accumulated']['e_ori_rad']:.2f} rad), open loop:", "",
            _table(rows, ["nominal from", "poses tracked", "stop", "executed vs nominal (RMS)", "worst demonstration vs executed (RMS)",
                          "nominal vs the ground truth's (registered in time)"]), "",
            "![pose estimates](seed002/se3/eval/trajectories.png)", "",
            "![imitation of the ground-truth nominal](seed002/imitation-truth/object_pose.png)", ""]


def _write_index(out: Path, summary: dict, servo_runs: dict) -> None:
    chans = ["vx", "vy", "vz", "ωx", "ωy", "ωz"]
    law_rows = [[r["law"], r["stop_reason"], f"{r['final_translation_error_m']:.2e}", f"{r['final_rotation_error_rad']:.2e}",
                 f"{r['path_length_m']:.3f}"] for r in summary["label_law"]["runs"]]
    off_rows = []
    for name, m in summary["offline"].items():
        off_rows.append([f"{name} MSE ×10⁻⁶"] + [f"{v:.4g}" for v in m["mse_paper"]["seed000_x1e-6_rad"]])
        off_rows.append([f"{name} RMSE / label std"] + [f"{v:.3f}" for v in m["rel_rmse"]])
    first = next(iter(summary["offline"].values()))
    off_rows.append(["PBVS λ=0.72 MSE ×10⁻⁶"] + [f"{v:.4g}" for v in first["pbvs"]["mse_paper"]["seed000_x1e-6_rad"]])
    lines = [
        "# fusionservo demo report", "", f"![coarse-to-fine episode: desired, current, difference]({summary['picture']})", "",
        f"Scene `{summary['scene']}`. Networks: the `servo` preset cut to "
        + ", ".join(f"{k} = {v}" for k, v in summary["budget"]["train"].items()) + ", then one DAgger round ("
        + ", ".join(f"{k} = {v}" for k, v in summary["budget"]["dagger"].items()) + "); policies run antisymmetric. "
        f"Quick mode: {summary['quick']}. Stage timings: "
        + ", ".join(f"{s['stage']} {s['seconds']} s" for s in summary["stages"]) + ".", "",
        "## 1. The label law of seed 000 Alg. 3 (free camera, λ = 0.25, seed 000's online poses)", "",
        _table(law_rows, ["law", "stop", "final ‖t‖ (m)", "final θ (rad)", "camera path (m)"]), "",
        "![label law](label_law.png)", "",
        "## 2. Dataset", "", f"`{summary['dataset']}` — ![montage](data/samples/montage.png)", "",
        "## 3. Offline evaluation on test pairs (seed 000 Table 2 units: m/s and rad/s, ×10⁻⁶)", "",
        _table(off_rows, ["model"] + chans), "",
        "Per-model tables and plots: `runs/<model>-dagger/eval/test/`.", "",
    ]
    for key, run in servo_runs.items():
        folder = "servo-sampled" if key == "sampled" else "servo-online"
        rows = [[n, a["episodes"], f"{a['success_rate']:.2f}", f"{a['strict_success_rate']:.2f}",
                 f"{a['median_final_translation_error_m']:.2e}", f"{a['median_final_rotation_error_rad']:.2e}",
                 f"{a['median_final_pixel_mse']:.1f}", f"{a['mean_sign_changes']:.1f}", a["stop_reasons"]]
                for n, a in run["aggregate"].items()]
        b = run["budget"]
        lines += [f"## Closed loop on the UR5: {key}", "",
                  f"Each episode has {b['max_steps']} steps of {b['dt']} s ({b['max_steps'] * b['dt']:.0f} s); the last column "
                  "says why each stopped: `converged` at the goal, `max_steps` out of steps (slow, not failed), "
                  "`diverged`, `lost_view`, `collision`, `joint_limit`, `singularity` or `invalid_command` failed.", "",
                  _table(rows, ["controller", "episodes", "success (1 cm, 1°)", "strict (1 mm, 0.1°)", "median ‖t‖ (m)",
                                "median θ (rad)", "median pixel MSE", "sign changes", "stops"]), "",
                  *(f"![{f}]({folder}/{f})" for f in run["figures"]), ""]
    lines += _seed002_lines(summary["seed002"])
    (out / "index.md").write_text("\n".join(lines))


def format_summary(summary: dict) -> str:
    """What a person reads in the terminal at the end of the demo."""
    lines = ["label law (free camera):"]
    lines += [f"  {r['law']:>14}: {r['stop_reason']:<9} final |t| = {r['final_translation_error_m']:.2e} m, "
              f"θ = {r['final_rotation_error_rad']:.2e} rad" for r in summary["label_law"]["runs"]]
    lines.append("offline test RMSE / label std (vx vy vz ωx ωy ωz):")
    lines += [f"  {n:>10}: " + " ".join(f"{v:.3f}" for v in m["rel_rmse"]) for n, m in summary["offline"].items()]
    for key, agg in summary["servo"].items():
        lines.append(f"closed loop ({key}):")
        lines += [f"  {n:>18}: success {a['success_rate']:.2f}, median final |t| {a['median_final_translation_error_m']:.2e} m, "
                  f"median pixel MSE {a['median_final_pixel_mse']:.1f}" for n, a in agg.items()]
    s = summary["seed002"]
    lines.append(f"seed 002 flip-box: pose network E_pos {s['pose']['e_pos_m']:.3f} m, E_ori {s['pose']['e_ori_rad']:.2f} rad")
    for source, m in s["imitation"].items():
        vs = m["errors"]["vs_nominal"]
        lines.append(f"  imitation from {source:>7}: {m['tracked']}/{m['steps']} poses tracked, stop {m['stop'] or 'none'}"
                     + (f", executed vs nominal {vs['position_m'] * 1e3:.2f} mm RMS" if vs else ""))
    return "\n".join(lines)
