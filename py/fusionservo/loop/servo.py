"""Closed-loop eye-in-hand servoing (seed 000 §4.3) on a kinematic UR5 or a free-flying camera.

The loop runs in Rust (``fusionservo-sim``): each step the scene is rendered from the camera's
pose by the same renderer that made the dataset, the controller gives a twist in the camera
frame, the loop rejects non-finite or out-of-range commands (never applied), saturates the twist
(whole-twist scaling, 1 m/s and π/2 rad/s), and the robot moves — by damped least squares on the
UR5 with joint position/speed limits, collision and singularity checks, or by ``wTc·exp(dt·ξ)``
for the free camera. Oracle controllers (``pbvs``, ``label``, ``ibvs``) run batched on both
cores without the GIL; a learned policy (``.onnx`` / ``.pt``) is called from Rust as a Python
callable. Episodes are deterministic: the same inputs give bit-identical trajectories.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import _core
from .. import geometry as g
from .._folders import check_replaceable, mark, output_lock
from .._io import write_json_atomic
from ..data.sampler import PoseSampler
from ..data.scene import Scene

ORACLES = tuple(_core.oracle_names())
DEG = math.pi / 180


@dataclass(frozen=True)
class LoopSettings:
    """Robot and loop parameters; defaults are ``fusionservo-sim``'s (``_core.loop_defaults()``:
    ViSP's camera simulator's and seed 000's).

    ``converge_twist`` (norm of the applied twist) and ``converge_pixel_mse`` (eq. 7) together
    stop an episode as converged (the pixel threshold is not ~0 because a camera a few µm off
    the goal flips a border column between texture and fill: up to ~20 on a textured scene); ``ur5_base`` (wTbase) and ``ur5_hand_eye`` (flangeTcamera)
    are 4×4 or ``None`` for the defaults of ``fusionservo-sim`` (see the README); ``diverge_factor``
    stops an episode as ``diverged`` once its translation error exceeds that many times the initial
    one (``None``: never).
    """

    _defaults = _core.loop_defaults()
    robot: str = _defaults["robot"]
    dt: float = _defaults["dt"]
    max_steps: int = _defaults["max_steps"]
    v_max: float = _defaults["v_max"]
    w_max: float = _defaults["w_max"]
    converge_twist: float = _defaults["converge_twist"]
    converge_pixel_mse: float = _defaults["converge_pixel_mse"]
    ur5_base: tuple | None = None
    ur5_hand_eye: tuple | None = None
    diverge_factor: float | None = _defaults["diverge_factor"]

    def __post_init__(self) -> None:
        if self.robot not in ("ur5", "free"):
            raise ValueError(f"robot must be 'ur5' or 'free', got {self.robot!r}")
        for name in ("ur5_base", "ur5_hand_eye"):
            v = getattr(self, name)
            if v is not None and np.asarray(v, float).shape != (4, 4):
                raise ValueError(f"{name} must be a 4×4 transform, got shape {np.shape(v)}")

    def to_core(self) -> dict:
        """The settings as the Rust binding takes them."""
        d = asdict(self)
        for name in ("ur5_base", "ur5_hand_eye"):
            d[name] = None if d[name] is None else [float(x) for x in np.asarray(d[name], float).ravel()]
        return d


@dataclass
class EpisodeResult:
    """One episode: per-step arrays (step 0 = the start) and its metrics."""

    controller: str
    stop_reason: str
    stop_detail: str
    time: np.ndarray
    poses: np.ndarray
    commanded_twist: np.ndarray
    applied_twist: np.ndarray
    translation_error: np.ndarray
    rotation_error: np.ndarray
    pixel_mse: np.ndarray
    desired_image: np.ndarray
    initial_image: np.ndarray
    final_image: np.ndarray
    metrics: dict
    mcap: str | None = None
    joints: np.ndarray | None = None
    joint_velocities: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    @classmethod
    def from_core(cls, d: dict) -> "EpisodeResult":
        """Wraps the dict the binding returns."""
        d = dict(d)
        d["metrics"] = json.loads(d["metrics"])
        return cls(**d)

    def row(self) -> dict:
        """The episode's line of ``summary.json``."""
        m = self.metrics
        return {"controller": self.controller, "stop_reason": self.stop_reason, "stop_detail": self.stop_detail,
                "steps": m["steps"], "final_translation_error_m": m["final_translation_error_m"],
                "final_rotation_error_rad": m["final_rotation_error_rad"], "final_pixel_mse": m["final_pixel_mse"],
                "steps_to_1cm_1deg": m["steps_to_1cm_1deg"], "steps_to_1mm_01deg": m["steps_to_1mm_01deg"],
                "sign_changes": m["sign_changes"], "total_variation": m["total_variation"],
                "success": m["success"], "strict_success": m["strict_success"], "mcap": self.mcap, **self.extra}


class PolicyController:
    """A learned policy as the loop's callable ``(current_rgb, desired_rgb) → twist``.

    It computes the maps the policy was trained with for each current image, and once per
    desired image (cached by content). ``map_smoothing`` = α ∈ [0, 1) feeds the network the
    exponential average ``Ā_t = α·Ā_{t−1} + (1 − α)·A_t`` of the current image's maps instead of
    ``A_t`` alone: SURF keypoints near the detector's threshold appear and vanish from one 40 ms
    step to the next, and the average keeps that flicker out of the command (α = 0: off). The
    average restarts at :meth:`reset` (each episode) and whenever the desired image changes.
    ``antisymmetric`` calls the policy on both image orders (:meth:`fusionservo.policy.Policy.__call__`).
    """

    def __init__(self, policy, name: str | None = None, map_smoothing: float = 0.0, antisymmetric: bool = False):
        if not (0.0 <= map_smoothing < 1.0):
            raise ValueError(f"map_smoothing must be in [0, 1), got {map_smoothing}")
        self.policy = policy
        self.name = name or Path(getattr(policy, "path", "policy")).name
        self.map_smoothing = float(map_smoothing)
        self.antisymmetric = bool(antisymmetric)
        self._desired: tuple[bytes, dict] | None = None
        self._average: dict[str, np.ndarray] | None = None

    def reset(self) -> None:
        """Forgets the map average (start of an episode)."""
        self._average = None

    def check_scene(self, scene: Scene) -> None:
        """Refuses, before any episode runs, a scene whose views the policy cannot take (else every
        step would raise and every episode stop as ``invalid_command``)."""
        size = tuple(getattr(self.policy, "image_size", scene.size))
        if size != scene.size:
            raise ValueError(f"policy {self.name} takes {size[0]}×{size[1]} images (its training dataset's), "
                             f"the scene is {scene.size[0]}×{scene.size[1]}; load the scene at the policy's size (servo --size)")

    def __call__(self, current: np.ndarray, desired: np.ndarray) -> np.ndarray:
        extra = {"antisymmetric": True} if self.antisymmetric else {}  # plain policy callables need not know it
        if not self.policy.maps:
            return self.policy(current, desired, **extra)
        key = hashlib.blake2b(desired.tobytes(), digest_size=16).digest()
        if self._desired is None or self._desired[0] != key:
            self._desired, self._average = (key, self.policy.maps_of(desired)), None
        now = {k: m.astype(np.float32) for k, m in self.policy.maps_of(current).items()}
        if self.map_smoothing > 0 and self._average is not None:
            a = self.map_smoothing
            now = {k: a * self._average[k] + (1 - a) * m for k, m in now.items()}
        self._average = now
        maps = {k: (np.rint(now[k]).astype(np.uint8), self._desired[1][k]) for k in self.policy.maps}
        return self.policy(current, desired, maps, **extra)


#: Prefix of a coarse-to-fine controller spec: ``coarse-to-fine:POLICY_FILE``.
COARSE_TO_FINE = "coarse-to-fine:"


def load_controller(spec: str, scene: Scene | None = None, map_smoothing: float = 0.0,
                    antisymmetric: bool = False) -> str | Callable:
    """A controller by name, as ``fusionservo servo --controller`` takes it:

    - ``pbvs`` / ``label`` / ``ibvs`` — the ground-truth oracles;
    - ``PATH.onnx`` / ``PATH.pt`` — a learned policy (named by its path, so two runs'
      ``export/model.onnx`` stay apart in tables);
    - ``photometric`` — photometric visual servoing alone (:mod:`.photometric`), built from
      ``scene``'s intrinsics and the depth of its plane seen from the desired (reference) pose;
    - ``coarse-to-fine:PATH.onnx`` — that policy, then photometric servoing once the images are
      close (:class:`.coarse_to_fine.CoarseToFine`, its switch rule).

    None but the oracles sees ground truth. ``map_smoothing`` and ``antisymmetric`` go to every
    policy's :class:`PolicyController`.
    """
    if spec in ORACLES:
        return spec
    if spec.endswith((".onnx", ".pt")) and not spec.startswith(COARSE_TO_FINE):
        from ..policy import load_policy

        return PolicyController(load_policy(spec), spec, map_smoothing, antisymmetric)
    if spec == "photometric" or spec.startswith(COARSE_TO_FINE):
        if scene is None:
            raise ValueError(f"controller {spec!r} needs the scene (its intrinsics and plane depth)")
        from .photometric import PhotometricServo

        fine = PhotometricServo.for_scene(scene)
        if spec == "photometric":
            return fine
        from .coarse_to_fine import CoarseToFine

        coarse = load_controller(spec[len(COARSE_TO_FINE):], map_smoothing=map_smoothing, antisymmetric=antisymmetric)
        if isinstance(coarse, str) or not isinstance(coarse, PolicyController):
            raise ValueError(f"{spec!r}: the coarse stage must be a .onnx/.pt policy file")
        return CoarseToFine(coarse, fine, name=spec)
    raise ValueError(f"controller must be one of {ORACLES}, photometric, a .onnx/.pt policy file or "
                     f"{COARSE_TO_FINE}POLICY_FILE, got {spec!r}")


def _as_matrices(poses: np.ndarray) -> np.ndarray:
    p = np.asarray(poses, float)
    if p.ndim == 1:
        p = p[None]
    if p.shape[-1] == 6 and p.ndim == 2:
        return g.pose_to_matrix(p)
    if p.shape[-2:] == (4, 4):
        return p.reshape(-1, 4, 4)
    raise ValueError(f"start poses must be (N, 6) or (N, 4, 4), got shape {p.shape}")


class _KeepsInterrupts:
    """A Python controller as the Rust loop calls it. The loop stops an episode as
    ``invalid_command`` on anything the callable raises; a ``KeyboardInterrupt`` or ``SystemExit``
    must stop the job instead, so it is kept in ``caught`` for the caller to re-raise."""

    def __init__(self, controller: Callable):
        self.controller, self.caught = controller, None

    def _keep(self, e: BaseException) -> None:
        if not isinstance(e, Exception):
            self.caught = e

    def __call__(self, current: np.ndarray, desired: np.ndarray):
        try:
            return self.controller(current, desired)
        except BaseException as e:
            self._keep(e)
            raise

    @contextmanager
    def watching_sigint(self) -> Iterator[None]:
        """Also keeps what the SIGINT handler raises: a Ctrl-C that arrives while Rust renders is
        raised at the first bytecode of :meth:`__call__`, before its ``try``."""
        previous = signal.getsignal(signal.SIGINT)
        if not callable(previous) or threading.current_thread() is not threading.main_thread():
            yield
            return

        def handler(signum, frame):
            try:
                previous(signum, frame)
            except BaseException as e:
                self._keep(e)
                raise

        signal.signal(signal.SIGINT, handler)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)


def check_fits(controller, scene: Scene) -> None:
    """Raises ``ValueError`` if ``controller`` cannot run on ``scene`` (its ``check_scene``, where it has one)."""
    if callable(getattr(controller, "check_scene", None)):  # policies and coarse-to-fine; oracles fit every scene
        controller.check_scene(scene)


def iter_episodes(
    scene: Scene,
    controller: str | Callable | PolicyController,
    starts: np.ndarray,
    desired: np.ndarray | None = None,
    lam: float = 0.25,
    settings: LoopSettings = LoopSettings(),
    mcap_dir: str | os.PathLike | None = None,
    scenario: str = "",
    interaction: str = "current",
    ibvs_side: float = 0.2,
    image_every: int = 1,
    name: str | None = None,
) -> Iterator[EpisodeResult]:
    """Servos from each start pose to ``desired`` (default: the scene's reference pose), yielding each
    episode as it finishes (what a caller has received survives an interruption).

    ``controller`` is an oracle name or a callable ``(current_rgb, desired_rgb) → 6 floats``;
    ``mcap_dir`` gets one MCAP log per episode (``<controller>_<index>.mcap``). A policy that does
    not fit the scene (:meth:`PolicyController.check_scene`) is refused before the first episode.
    An ``Exception`` the callable raises stops its episode as ``invalid_command``; a
    ``KeyboardInterrupt`` or ``SystemExit`` stops the job at once and is re-raised (the cut
    episode's log is removed).
    """
    starts_m = np.ascontiguousarray(_as_matrices(starts))
    desired_m = np.ascontiguousarray(_as_matrices(scene.reference_pose if desired is None else desired)[0])
    if not (math.isfinite(lam) and lam > 0):
        raise ValueError(f"lam must be finite and > 0, got {lam}")
    check_fits(controller, scene)
    label = controller if isinstance(controller, str) else (name or getattr(controller, "name", "policy"))
    paths = None
    if mcap_dir is not None:
        Path(mcap_dir).mkdir(parents=True, exist_ok=True)
        safe = _core.log_file_stem(label)  # the rule of fusionservo-loop: safe characters, no hidden files
        paths = [str(Path(mcap_dir) / f"{safe}_{i:03d}.mcap") for i in range(len(starts_m))]
    args, core_settings = scene.core_args(), settings.to_core()
    if isinstance(controller, str):
        if controller not in ORACLES:
            raise ValueError(f"controller must be one of {ORACLES} or a callable, got {controller!r}")
        # One batch per core count of episodes (Rust runs a batch in parallel without the GIL): a
        # Ctrl-C is raised between batches, and the finished episodes have been yielded by then.
        step = os.cpu_count() or 1
        for a in range(0, len(starts_m), step):
            out = _core.run_oracle_episodes(args, core_settings, controller, float(lam), starts_m[a:a + step], desired_m,
                                            float(ibvs_side), interaction, None if paths is None else paths[a:a + step],
                                            scenario, int(image_every))
            yield from (EpisodeResult.from_core(d) for d in out)
        return
    if not callable(controller):
        raise ValueError(f"controller must be an oracle name or a callable, got {type(controller).__name__}")
    guarded = _KeepsInterrupts(controller)
    for i, start in enumerate(starts_m):
        if hasattr(controller, "reset"):  # stateful controllers (coarse-to-fine) start each episode afresh
            controller.reset()
        with guarded.watching_sigint():
            d = _core.run_policy_episode(args, core_settings, guarded, label, np.ascontiguousarray(start), desired_m,
                                         None if paths is None else paths[i], scenario, int(image_every))
        if guarded.caught is not None:
            if paths is not None:  # the log of a cut episode would claim an invalid command
                Path(paths[i]).unlink(missing_ok=True)
            raise guarded.caught
        result = EpisodeResult.from_core(d)
        if hasattr(controller, "report"):
            result.extra.update(controller.report())
        yield result


def run_episodes(*args, **kwargs) -> list[EpisodeResult]:
    """The episodes of :func:`iter_episodes` (same arguments) as a list."""
    return list(iter_episodes(*args, **kwargs))


#: σ multipliers of the start-pose spreads.
SPREADS = {"dataset": 1.0, "wide": 2.0, "large": 4.0}


def start_poses(scene: Scene, n: int, seed: int, spread: str = "dataset", sampler: PoseSampler | None = None) -> np.ndarray:
    """``n`` start poses ``(n, 6)`` around the scene's reference pose.

    ``spread="dataset"`` draws from the dataset's sampler (seed 000 §3); ``"wide"`` from the
    same sampler with every σ doubled, ``"large"`` with every σ ×4 (bounds unchanged: r_z up to
    ±45°) — starts the network has rarely or never seen, where the classical photometric stage
    alone fails. Use a seed the dataset did not use (held-out starts).
    """
    if spread not in SPREADS:
        raise ValueError(f"spread must be one of {tuple(SPREADS)}, got {spread!r}")
    base = sampler or PoseSampler()
    base = PoseSampler(tuple(SPREADS[spread] * s for s in base.sigma), base.bounds, base.max_rejection_rounds)
    return base.sample(scene.reference_pose, int(n), np.random.default_rng([seed, 2]))


def aggregate(results: Sequence[EpisodeResult]) -> dict:
    """Per-controller success rates (final error < 1 cm and 1°; strict: 1 mm and 0.1°), errors, steps
    — ``fusionservo-sim``'s ``Aggregate``, the same numbers ``fusionservo-loop`` prints."""
    return {name: dict(_core.aggregate_episodes([r.metrics for r in results if r.controller == name]))
            for name in dict.fromkeys(r.controller for r in results)}


#: Scenarios of random start poses and the spread of ``start_poses`` each one uses.
STARTS = {"sampled": "dataset", "wide": "wide", "large": "large"}


#: The folder kind of a report (:mod:`fusionservo._folders`) and what ``run_servo`` writes beside ``mcap/``.
REPORT_KIND = "servo report"
FIGURES = ("twists.png", "pixel_mse.png", "errors.png", "montage.png")
REPORT_FILES = ("summary.json", *FIGURES)


def run_servo(
    scene: Scene,
    controllers: Sequence[str | PolicyController],
    out: str | os.PathLike,
    episodes: int = 20,
    seed: int = 1000,
    scenario: str = "sampled",
    lam: float = 0.25,
    settings: LoopSettings = LoopSettings(),
    mcap: bool = True,
    image_every: int = 5,
    plot_episodes: int = 3,
    progress: bool = True,
) -> dict:
    """Runs every controller from the same start poses and writes the report folder ``out``.

    ``scenario`` is ``sampled`` (``episodes`` starts from the dataset's sampler, seed ``seed``),
    ``wide`` (σ doubled), ``large`` (σ ×4), ``seed000-online`` (seed 000's online-test displacement applied to
    the scene) or a ViSP example (``visp-ibvs-4pts``, ``visp-servoSimu3D-cdMc``: free camera,
    their own poses, gain and timing, the scene's plane as ViSP's object plane). Writes
    ``summary.json`` (``episodes`` rows and per-controller ``aggregate``), ``twists.png``,
    ``pixel_mse.png``, ``errors.png``, ``montage.png`` and ``mcap/*.mcap``.

    ``out`` must be new, empty or a servo report (refused otherwise, and while another process
    writes it); what an earlier run wrote there is removed first, so the folder holds exactly what
    its summary lists. Interrupted (Ctrl-C, or any error), the summary of the episodes finished so
    far is written with ``"interrupted"`` saying why, and the exception is re-raised.
    """
    from tqdm import tqdm

    from . import report  # matplotlib: only when a report is written
    from .scenarios import SCENARIOS, VispScenario, relative_start

    out = Path(out)
    if not controllers:
        raise ValueError("controllers must name at least one controller")
    desired = None
    if scenario in STARTS:
        if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)) or episodes < 1:
            raise ValueError(f"episodes must be an integer ≥ 1 (start poses of the {scenario} scenario), got {episodes}")
        starts = g.pose_to_matrix(start_poses(scene, episodes, seed, STARTS[scenario]))
    elif isinstance(SCENARIOS.get(scenario), VispScenario):
        if not isinstance(scene, Scene):
            raise ValueError(f"scenario {scenario!r} re-anchors a planar scene on ViSP's object plane; {scene.name} is a mesh scene")
        visp = SCENARIOS[scenario]
        initial, desired = visp.poses()
        # ViSP's object plane z = 0 seen by the desired camera: the scene is re-anchored there.
        scene = Scene.from_image(scene.name, scene.image, scene.K, g.matrix_to_pose(desired), ((0, 0, 1), 0.0), scene.kmeans)
        starts, lam = initial[None], visp.lam
        settings = LoopSettings(robot="free", dt=visp.dt, max_steps=visp.iterations, v_max=settings.v_max, w_max=settings.w_max,
                                converge_twist=settings.converge_twist, converge_pixel_mse=settings.converge_pixel_mse)
    elif scenario in SCENARIOS:
        starts = relative_start(SCENARIOS[scenario], scene.reference_pose)[None]
    else:
        raise ValueError(f"scenario must be one of {(*STARTS, *SCENARIOS)}, got {scenario!r}")
    labels = [c if isinstance(c, str) else getattr(c, "name", "policy") for c in controllers]
    if len(set(labels)) != len(labels):
        raise ValueError(f"controllers need distinct names to be told apart in the summary, got {labels}")
    for c in controllers:
        check_fits(c, scene)
    with output_lock(out):
        check_replaceable(out, REPORT_KIND, overwrite=False)
        mark(out, REPORT_KIND)
        _clear_report(out)
        results: list[EpisodeResult] = []
        figures: list[str] = []
        summary = {"scenario": scenario, "scene": scene.name, "seed": seed, "lambda": lam, "settings": asdict(settings),
                   "success": "final translation error < 1 cm and rotation error < 1°; strict: < 1 mm and < 0.1°"}
        try:
            for c in tqdm(controllers, desc="controllers", disable=not progress):
                for r in iter_episodes(scene, c, starts, desired, lam, settings, out / "mcap" if mcap else None, scenario,
                                       interaction=getattr(SCENARIOS.get(scenario), "interaction", "current"),
                                       image_every=image_every):
                    results.append(r)
            names = list(dict.fromkeys(r.controller for r in results))
            shown = [r for n in names for r in [r for r in results if r.controller == n][:plot_episodes]]
            first = [next(r for r in results if r.controller == n) for n in names]
            figures.append(report.plot_twists(first, out / "twists.png", f"{scenario}: first episode of each controller").name)
            figures.append(report.plot_pixel_mse(shown, out / "pixel_mse.png", f"{scenario}: pixel MSE (seed 000 eq. 7)").name)
            figures.append(report.plot_errors(shown, out / "errors.png").name)
            figures.append(report.montage(first, out / "montage.png").name)
        except BaseException as e:
            # What is complete is written, marked, and nothing it does not list stays beside it.
            summary["interrupted"] = type(e).__name__ + (f": {e}" if isinstance(e, Exception) else "")
            _write_summary(out, summary, results, figures)
            raise
        return _write_summary(out, summary, results, figures)


def _clear_report(out: Path) -> None:
    """Removes what an earlier or killed ``run_servo`` wrote into ``out``, and nothing else: its
    files, their hidden temporaries, and its MCAP logs (finished or ``.partial``)."""
    for name in REPORT_FILES:
        for p in (out / name, *out.glob(f".{name}.*.tmp")):
            p.unlink(missing_ok=True)
    _prune_logs(out / "mcap", set())


def _prune_logs(folder: Path, keep: set[str]) -> None:
    """Removes the MCAP logs in ``folder`` not named in ``keep`` (and the folder, if that empties it)."""
    if not folder.is_dir():
        return
    for p in folder.iterdir():
        if p.is_file() and p.name.endswith((".mcap", ".mcap.partial")) and p.name not in keep:
            p.unlink()
    if not any(folder.iterdir()):
        folder.rmdir()


def _write_summary(out: Path, summary: dict, results: list[EpisodeResult], figures: list[str]) -> dict:
    summary = {**summary, "episodes": [r.row() for r in results], "aggregate": aggregate(results), "figures": figures}
    _prune_logs(out / "mcap", {Path(r.mcap).name for r in results if r.mcap})
    for name in set(FIGURES) - set(figures):  # a figure cut while it was drawn
        (out / name).unlink(missing_ok=True)
    write_json_atomic(out / "summary.json", summary, default=float)
    return summary
