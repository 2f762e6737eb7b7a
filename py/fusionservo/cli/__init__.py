"""The ``fusionservo`` command line: parses arguments and calls the Python API."""

from __future__ import annotations

import argparse
import json
import sys


def _demo(args: argparse.Namespace) -> int:
    from ..demo import format_summary, run_demo

    summary = run_demo(out=args.out, quick=args.quick, progress=not args.quiet, scene=args.scene)
    print(format_summary(summary))
    print(f"\nreport written to {args.out}/index.md")
    return 0


def _doctor(args: argparse.Namespace) -> int:
    from ..doctor import format_report, report

    r = report()
    print(json.dumps(r, indent=2) if args.json else format_report(r))
    return 0


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be {n} comma-separated numbers, got {text!r}") from None
    if len(values) != n:
        raise argparse.ArgumentTypeError(f"{what} must be {n} comma-separated numbers, got {len(values)}")
    return values


def _scene(args: argparse.Namespace, kmeans: dict | None = None):
    """The scene of ``--scene`` at ``--size``: a photograph on its plane (``--pose``, ``--fov``), a
    mesh scene (which brings its own camera and reference pose), or with ``--planar`` the mesh
    scene's planar approximation."""
    from ..data.mesh_scene import MeshScene, is_mesh_spec
    from ..data.scene import Scene

    if not is_mesh_spec(args.scene):
        if args.planar:
            raise ValueError(f"--planar approximates a mesh scene (rgbd:motorcycle or PATH.npz) by a plane; {args.scene!r} is one already")
        return Scene.load(args.scene, args.size, args.pose, args.fov, kmeans=kmeans)
    scene = MeshScene.load(args.scene, args.size)
    return scene.planar_approximation() if args.planar else scene


def _generate(args: argparse.Namespace) -> int:
    import math

    from ..data.dataset import check_resources, generate
    from ..data.sampler import PoseSampler

    deg = math.pi / 180
    check_resources(args.n, args.size)  # memory, before the photograph is resized to --size
    scene = _scene(args, kmeans={"k": args.kmeans_k, "seed": args.kmeans_seed, "max_iter": 50})
    sampler = PoseSampler(
        sigma=(args.sigma_t,) * 3 + (args.sigma_rxy * deg, args.sigma_rxy * deg, args.sigma_rz * deg),
        bounds=(args.bound_xy, args.bound_xy, args.bound_z) + (args.bound_r * deg,) * 3,
    )
    ds = generate(args.out, scene, n=args.n, seed=args.seed, lam=args.lam, split=args.split, sampler=sampler,
                  overwrite=args.overwrite, progress=not args.quiet)
    summary = {"out": str(ds.root), "n_images": ds.n_images, "image_size": list(ds.image_size),
               "scene": ds.meta["scene"], "fill_rgb": ds.meta["background"]["fill_rgb"],
               "splits": ds.meta["splits"], "seed": ds.meta["seed"], "lambda": ds.lam}
    print(json.dumps(summary, indent=2))
    return 0


def _demos(args: argparse.Namespace) -> int:
    from ..data.demos import DemoSettings, generate_demos

    rows, cols = _grid(args.size, "--size")
    settings = DemoSettings(size=(rows, cols), fps=args.fps, frames=args.frames, seed=args.seed, baseline_m=args.baseline,
                            localization_noise=args.localization_noise)
    demos = generate_demos(args.out, args.task, settings, overwrite=args.overwrite, progress=not args.quiet)
    print(json.dumps({"out": str(demos.root), "task": args.task, "frames": [d.info["frames"] for d in demos.demos],
                      "size": demos.meta["size"], "fps": demos.meta["fps"],
                      "previews": [str(demos.root / d.info["folder"] / "montage.png") for d in demos.demos]}, indent=2))
    return 0


def _maps(args: argparse.Namespace) -> int:
    import time

    from ..maps import MapSpec, compute_maps
    from ..maps.kinds import MOMENT_KINDS, SEG_VARIANTS

    if args.kind in MOMENT_KINDS:
        params = {"grid": _grid(args.grid), "overlap": args.overlap, "foreground": args.foreground}
    elif args.kind in SEG_VARIANTS:
        params = {"disturb_px": args.disturb_px} if args.kind in ("seg-dilate", "seg-erode") else {}
    else:
        params = {"f_s": args.f_s, "f_sd": args.f_sd}
        if args.kind == "surf":
            params.update(hessian_threshold=args.hessian_threshold, n_octaves=args.n_octaves, n_octave_layers=args.n_octave_layers)
    params = {k: v for k, v in params.items() if v is not None}
    t0 = time.perf_counter()
    stored = compute_maps(args.data, MapSpec(args.kind, params), overwrite=args.overwrite, progress=not args.quiet,
                          variant=args.variant)
    summary = {"data": args.data, "name": stored.meta["name"], "kind": args.kind, "params": stored.meta["params"], "channels": stored.meta["channels"],
               "shape": list(stored.maps.shape), "folder": str(stored.folder), "seconds": round(time.perf_counter() - t0, 3)}
    print(json.dumps(summary, indent=2))
    return 0


def _servo(args: argparse.Namespace) -> int:
    from ..loop.servo import LoopSettings, load_controller, run_servo

    scene = _scene(args)
    controllers = [load_controller(c, scene, args.map_smoothing, args.antisymmetric) for c in args.controller]
    settings = LoopSettings(robot=args.robot, dt=args.dt, max_steps=args.max_steps)
    summary = run_servo(scene, controllers, args.out, episodes=args.episodes, seed=args.seed, scenario=args.scenario,
                        lam=args.lam, settings=settings, mcap=not args.no_mcap, progress=not args.quiet)
    print(json.dumps({"out": args.out, "scenario": summary["scenario"], "aggregate": summary["aggregate"],
                      "figures": summary["figures"]}, indent=2))
    return 0


def _grid(text: str, what: str = "--grid") -> tuple[int, int]:
    try:
        rows, cols = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"{what} must be ROWSxCOLS like 12x16, got {text!r}") from None
    return rows, cols


class _Parser(argparse.ArgumentParser):
    """Reports a usage error as one line on stderr, exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    ap = _Parser(prog="fusionservo", description="Deep-learning visual servoing with early fusion.")
    from .. import __version__

    ap.add_argument("--version", action="version", version=f"fusionservo {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    demo = sub.add_parser("demo", help="run the main job on the embedded default scene (or your photograph)")
    demo.add_argument("--out", default="runs/demo", help="report folder (default: runs/demo)")
    demo.add_argument("--scene", default="builtin:coffee",
                      help="builtin:NAME or an image file: the photograph the whole pipeline runs on (default builtin:coffee)")
    demo.add_argument("--quick", action="store_true", help="shrink every stage to seconds (a smoke test)")
    demo.add_argument("--quiet", action="store_true", help="no progress bars")
    demo.set_defaults(func=_demo)

    doc = sub.add_parser("doctor", help="print what a bug report needs: versions, CPU features, GPUs, install locations")
    doc.add_argument("--json", action="store_true", help="the same report as JSON")
    doc.set_defaults(func=_doctor)

    from ..data.scene import BUILTIN_SCENES, DEFAULT_FOV_DEG, DEFAULT_POSE, DEFAULT_SCENE, DEFAULT_SIZE

    gen = sub.add_parser("generate", help="render the synthetic dataset of seed 000 §3 from one photograph")
    gen.add_argument("--scene", default=DEFAULT_SCENE,
                     help=f"builtin:NAME ({', '.join(BUILTIN_SCENES)}) or an image file (a plane), or a mesh scene: "
                          f"rgbd:motorcycle or an RGB-D capture PATH.npz (default {DEFAULT_SCENE})")
    gen.add_argument("--pose", type=lambda t: _floats(t, 6, "--pose"), default=DEFAULT_POSE,
                     help="reference camera pose x,y,z,φ,θ,ψ in m and rad (default 0,0,0.746,π,0,0: looking straight down)")
    gen.add_argument("--n", type=int, default=600, help="number of images (default 600 → 359,400 pairs)")
    gen.add_argument("--size", type=int, default=DEFAULT_SIZE, help="working image side in px (default 227)")
    gen.add_argument("--fov", type=float, default=DEFAULT_FOV_DEG, help="horizontal field of view in degrees (default 60)")
    gen.add_argument("--seed", type=int, default=0, help="seed of the pose sampler and the split (default 0)")
    gen.add_argument("--lambda", dest="lam", type=float, default=0.25, help="label-law gain λ (default 0.25)")
    gen.add_argument("--split", choices=["pair", "image"], default="pair", help="split mode (default pair, the paper's)")
    gen.add_argument("--sigma-t", type=float, default=0.01, help="σ of x, y, z in m (default 0.01)")
    gen.add_argument("--sigma-rxy", type=float, default=2.0, help="σ of r_x, r_y in degrees (default 2)")
    gen.add_argument("--sigma-rz", type=float, default=4.0, help="σ of r_z in degrees (default 4)")
    gen.add_argument("--bound-xy", type=float, default=0.1, help="bound on |x|, |y| in m (default 0.1)")
    gen.add_argument("--bound-z", type=float, default=0.15, help="bound on |z| in m (default 0.15)")
    gen.add_argument("--bound-r", type=float, default=45.0, help="bound on each |rotation| in degrees (default 45)")
    gen.add_argument("--kmeans-k", type=int, default=3, help="clusters of the background k-means (default 3)")
    gen.add_argument("--kmeans-seed", type=int, default=0, help="seed of the background k-means (default 0)")
    gen.add_argument("--planar", action="store_true",
                     help="a mesh scene's planar approximation instead: its reference view on the plane at its median "
                          "depth, rendered by homography (seed 000's recipe; MeshScene.planar_approximation)")
    gen.add_argument("--overwrite", action="store_true", help="replace a dataset with other parameters in --out")
    gen.add_argument("--quiet", action="store_true", help="no progress bar")
    gen.add_argument("--out", required=True, help="dataset folder")
    gen.set_defaults(func=_generate)

    from ..data.demos import DEFAULT_BASELINE_M, DEFAULT_FPS, TASKS

    dm = sub.add_parser("demos", help="render seed 002's RGB-D stereo demonstrations of a table-top task, seen from three robot poses")
    dm.add_argument("--task", required=True, choices=TASKS, help="; ".join(f"{k}: {t.description}" for k, t in TASKS.items()))
    dm.add_argument("--frames", type=int, help="frames over the three demonstrations (default the seed's: 623 flip-box, "
                                               "1253 sweep, 600 for the others)")
    dm.add_argument("--size", default="168x384", help="image HxW in px (default 168x384, the seed's)")
    dm.add_argument("--fps", type=float, default=DEFAULT_FPS, help="frame rate (default 30)")
    dm.add_argument("--baseline", type=float, default=DEFAULT_BASELINE_M, help="stereo baseline in m (default 0.12)")
    dm.add_argument("--localization-noise", type=lambda t: _floats(t, 2, "--localization-noise"), default=(0.0, 0.0),
                    help="σ of the measured base pose g_wr: metres,radians (default 0,0: exact)")
    dm.add_argument("--seed", type=int, default=0, help="seed of the path noise, viewpoints and sensor (default 0)")
    dm.add_argument("--overwrite", action="store_true", help="replace demonstrations made with other parameters")
    dm.add_argument("--quiet", action="store_true", help="no progress bar")
    dm.add_argument("--out", required=True, help="demonstrations folder")
    dm.set_defaults(func=_demos)

    from ..maps import KINDS

    mp = sub.add_parser("maps", help="compute and cache the early-fusion maps of every image of a dataset")
    mp.add_argument("--data", required=True, help="dataset folder (from `fusionservo generate`)")
    mp.add_argument("--kind", required=True, choices=KINDS, help="map kind")
    mp.add_argument("--variant", help="store as KIND@VARIANT, beside other parameter sets of the kind (train with --maps KIND@VARIANT)")
    mp.add_argument("--f-s", type=int, help="point kernel side, odd (default: odd nearest to 10%% of the short side)")
    mp.add_argument("--f-sd", type=float, help="point kernel std in px (default 5·short side/720)")
    mp.add_argument("--hessian-threshold", type=float, help="SURF hessianThreshold (default 100, OpenCV's)")
    mp.add_argument("--n-octaves", type=int, help="SURF octaves (default 4)")
    mp.add_argument("--n-octave-layers", type=int, help="SURF layers per octave (default 3)")
    mp.add_argument("--grid", default="12x16", help="moment cells ROWSxCOLS (default 12x16; the paper also 24x40)")
    mp.add_argument("--overlap", action="store_true", help="moment cells overlap each neighbour by 25%%")
    mp.add_argument("--foreground", choices=["dark", "light"], default="dark", help="Otsu side of the objects (default dark)")
    mp.add_argument("--disturb-px", type=int, default=3, help="square side of seg-dilate / seg-erode, 1..7 (default 3)")
    mp.add_argument("--overwrite", action="store_true", help="replace maps computed with other parameters")
    mp.add_argument("--quiet", action="store_true", help="no progress bar")
    mp.set_defaults(func=_maps)

    from ..loop.scenarios import SCENARIOS
    from ..loop.servo import STARTS

    sv = sub.add_parser("servo", help="closed-loop servoing episodes on a UR5 or a free camera, with logs and plots")
    sv.add_argument("--scene", default=DEFAULT_SCENE,
                    help=f"builtin:NAME or an image file (a plane), or a mesh scene: rgbd:motorcycle or an RGB-D capture "
                         f"PATH.npz (rgb, depth, K), seen through its own camera (default {DEFAULT_SCENE})")
    sv.add_argument("--pose", type=lambda t: _floats(t, 6, "--pose"), default=DEFAULT_POSE,
                    help="desired (reference) camera pose x,y,z,φ,θ,ψ (default 0,0,0.746,π,0,0)")
    sv.add_argument("--size", type=int, default=DEFAULT_SIZE, help="image side in px (default 227)")
    sv.add_argument("--fov", type=float, default=DEFAULT_FOV_DEG, help="horizontal field of view in degrees (default 60)")
    sv.add_argument("--controller", action="append", required=True,
                    help="pbvs | label | ibvs (ground truth) | photometric | PATH.onnx | PATH.pt | "
                         "coarse-to-fine:PATH.onnx; repeat to compare several")
    sv.add_argument("--scenario", default="sampled", choices=(*STARTS, *SCENARIOS),
                    help="start poses: sampled (dataset sampler), wide (σ×2), large (σ×4), or a named scenario (default sampled)")
    sv.add_argument("--episodes", type=int, default=20, help="start poses for sampled/wide (default 20)")
    sv.add_argument("--seed", type=int, default=1000, help="seed of the start poses (default 1000, held out from datasets)")
    sv.add_argument("--lambda", dest="lam", type=float, default=0.25, help="oracle gain λ (default 0.25, seed 000)")
    sv.add_argument("--planar", action="store_true",
                    help="servo in a mesh scene's planar approximation (as generate --planar) instead of the mesh")
    sv.add_argument("--robot", choices=["ur5", "free"], default="ur5", help="camera carrier (default ur5)")
    sv.add_argument("--dt", type=float, default=0.04, help="control period in s (default 0.04)")
    sv.add_argument("--max-steps", type=int, default=1000, help="step budget per episode (default 1000)")
    sv.add_argument("--map-smoothing", type=float, default=0.0,
                    help="α of the exponential average of each policy's current maps, in [0, 1) (default 0: off)")
    sv.add_argument("--antisymmetric", action="store_true",
                    help="run each policy on both image orders, (f(I, I*) − f(I*, I))/2: no output at the goal")
    sv.add_argument("--no-mcap", action="store_true", help="do not write MCAP episode logs")
    sv.add_argument("--quiet", action="store_true", help="no progress bar")
    sv.add_argument("--out", required=True, help="report folder")
    sv.set_defaults(func=_servo)

    from . import hand_eye, imitate, learning, live, se3

    learning.register(sub)
    se3.register(sub)
    imitate.register(sub)
    hand_eye.register(sub)
    live.register(sub)
    return ap


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C would be so that a command stops the same clean way."""


def _on_sigterm(signum, frame) -> None:
    raise Terminated()


def _interrupt_behind(e: BaseException) -> KeyboardInterrupt | None:
    """The Ctrl-C or SIGTERM this exception was raised while handling, if any."""
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return e
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return None


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; bad input exits 2 with a one-line message, Ctrl-C exits
    130 and SIGTERM 143 (the shell's statuses) once the command has written what it had completed."""
    import signal
    import threading

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if main_thread else None
    try:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as e:  # usage errors and --help: the parser has printed its one line
            return int(e.code or 0)
        try:
            return args.func(args)
        except Exception as e:
            stop = _interrupt_behind(e)
            if stop is not None:  # a library failed while unwinding our interrupt (torch.save does)
                raise stop from e
            if not isinstance(e, (ValueError, OSError)):
                raise
            print(f"fusionservo {args.command}: error: {e}", file=sys.stderr)
            return 2
    except KeyboardInterrupt as e:
        terminated = isinstance(e, Terminated)
        print(f"fusionservo: {'terminated' if terminated else 'interrupted'}", file=sys.stderr)
        return 143 if terminated else 130
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)  # in-process callers (tests, notebooks) get theirs back


if __name__ == "__main__":
    sys.exit(main())
