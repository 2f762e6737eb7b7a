"""Training seed 002's pose network on a demonstrations folder (issue 14 item 3):
``fusionservo se3 train --demos DIR --mode self|semi --preset cpu --out RUN``.

Every consecutive pair ``(t, t+1)`` of every demonstration is a training sample (``max_gap = k``
adds the pairs ``(t, t+2) … (t, t+k)``: larger motions between the two frames; the seed trains
and tests on the same frames: self-supervision needs no held-out labels). The frames are resized
to the preset's input size (area for RGB, nearest for depth and mask, ``K`` scaled about the
pixel corner). ``mode="supervised"`` is the control that needs labels: ``weights.target_translation``
× the squared error of each frame's predicted translation against the true ``cTo``'s plus
``weights.target_rotation`` × that of its rotation matrix, nothing else (what the network can learn when the signal is not the question).
``init="motion"`` (the default) trains the first ``init_epochs`` epochs (default: all of them)
with that same regression against poses that need no labels — each demonstration's pair motions
solved on the seed's own losses and accumulated (:mod:`.relative_motion`, kept in
``RUN/motion_poses.npz``) — beside the decoder's RGB and depth terms (``augment_deg > 0``: each
pair seen by a camera turned at random by up to that many degrees, its targets turned with it,
:mod:`.augment`); the mode's objective
takes over for the epochs after. From one constant pose the seed's objective grows no rotation
(``scripts/se3_free_poses.py``), and after a motion start it undoes the rotation the network had
learned (docs/guide/demos.md): hence the default. The start draws its pairs by motion
(``pair_sampling="motion"``, :func:`motion_weights`) and Adam's rate decays by a half cosine
(``lr_schedule="cosine"``): both let the network fit the few frames of each flip, not only the rests.
``motion_size`` solves the start's pair motions on frames of another size than the network's
input (the poses are the camera's, whatever the size).
``mode="self"`` uses the losses of :mod:`.objective` only; ``mode="semi"`` takes the world
poses of the two end frames of each demonstration as known (seed 002 §IV.B): its motion start
holds them in the pose graph (:func:`.relative_motion.motion_poses` ``ends``), and the mode's
objective after the start adds the benchmark loss (eq. 11) on those frames. A run folder holds ``se3.json`` (the resolved config and what
the demonstrations were), ``checkpoint.pt`` (weights, optimizer, RNG, epoch; written atomically
after each epoch, so ``--resume`` continues a killed run), ``model.pt`` (the final weights) and
``metrics.csv``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import time
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from .. import geometry as g
from .._folders import check_replaceable, clear_stale_writes, output_lock
from .._io import read_json, write_bytes_atomic, write_text_atomic
from ..data.demos import Demonstrations, load_demos
from ..learn.run_folder import RunError, load_pt, save_atomic
from .augment import random_rotations, rotate_views
from .network import HEADS, INPUTS, ROTATIONS, PoseUNet
from .objective import WARP_DEPTHS, KnownPoses, LossWeights, pose_regression, siamese_loss
from .presets import PRESETS

FORMAT_VERSION = 1
META = "se3.json"
MODES = ("self", "semi", "supervised")
INITS = ("motion", "none")
#: ``uniform``: every pair as likely (the seed's); ``motion``: pairs drawn, with replacement, in proportion to the object's
#: motion between their frames in the motion start's targets (:func:`motion_weights`): a flip that lasts a few frames
#: then weighs as much as a long rest, whose frames all look alike.
PAIR_SAMPLING = ("uniform", "motion")
#: ``constant``: Adam at ``lr`` throughout; ``cosine``: ``lr`` decayed to 0 over the epochs (half a cosine).
LR_SCHEDULES = ("constant", "cosine")
DEFAULTS = {"demos": None, "out": None, "mode": "self", "preset": "cpu", "seed": 0, "bench_weight": 10.0, "head": "anchored",
            "warp_depth": "completed", "max_gap": 1, "init": "motion", "init_epochs": None, "init_steps": 300, "augment_deg": 0.0,
            "lr_schedule": "cosine", "inputs": "rgbdm", "rotation": None, "crop": None, "pair_sampling": None,
            "motion_size": None,
            "weights": asdict(LossWeights()), **PRESETS["cpu"]}
RUNTIME = ("resume", "progress")


def resolve(config: Mapping) -> dict:
    """The preset's values under ``config``'s, checked."""
    unknown = sorted(set(config) - set(DEFAULTS) - set(RUNTIME))
    if unknown:
        raise ValueError(f"unknown se3 config keys {unknown}; known: {sorted(DEFAULTS)}")
    preset = config.get("preset", "cpu")
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {tuple(PRESETS)}")
    cfg = {**DEFAULTS, **PRESETS[preset], **{k: v for k, v in config.items() if k not in RUNTIME}}
    cfg["weights"] = asdict(LossWeights(**{**asdict(LossWeights()), **dict(config.get("weights") or {})}))
    if cfg["warp_depth"] not in WARP_DEPTHS:
        raise ValueError(f"warp_depth must be one of {WARP_DEPTHS}, got {cfg['warp_depth']!r}")
    if cfg["head"] not in HEADS:
        raise ValueError(f"head must be one of {HEADS}, got {cfg['head']!r}")
    if cfg["inputs"] not in INPUTS:
        raise ValueError(f"inputs must be one of {INPUTS}, got {cfg['inputs']!r}")
    if cfg["head"] == "anchored" and cfg["inputs"] != "rgbdm":
        raise ValueError("head 'anchored' needs the mask among the inputs: set inputs 'rgbdm'")
    if cfg["crop"] is None:  # the object window wherever there is a mask to centre it on
        cfg["crop"] = 32 if cfg["inputs"] == "rgbdm" else 0
    # Poses to weigh pairs by: the true ones (supervised) or the motion start's targets.
    has_poses = cfg["mode"] == "supervised" or (cfg["init"] == "motion" and cfg["init_epochs"] != 0)
    if cfg["pair_sampling"] is None:  # by motion wherever there are poses to measure it on
        cfg["pair_sampling"] = "motion" if has_poses else "uniform"
    if isinstance(cfg["crop"], bool) or not isinstance(cfg["crop"], int) or cfg["crop"] < 0 or cfg["crop"] % 8 \
            or (cfg["crop"] and cfg["inputs"] != "rgbdm"):
        raise ValueError(f"crop (the object window's side, pixels) must be 0 or a multiple of 8 with inputs 'rgbdm', "
                         f"got {cfg['crop']!r} with inputs {cfg['inputs']!r}")
    if cfg["pair_sampling"] not in PAIR_SAMPLING:
        raise ValueError(f"pair_sampling must be one of {PAIR_SAMPLING}, got {cfg['pair_sampling']!r}")
    if cfg["pair_sampling"] == "motion" and not has_poses:
        raise ValueError("pair_sampling 'motion' weighs pairs by the motion start's targets: it needs init 'motion' "
                         "with init_epochs ≠ 0, or mode 'supervised'")
    if cfg["rotation"] is None:  # the head's own: the twist head has no rotation output of its own
        cfg["rotation"] = "vector" if cfg["head"] == "twist" else "6d"
    if cfg["rotation"] not in ROTATIONS or (cfg["rotation"] == "6d" and cfg["head"] == "twist"):
        raise ValueError(f"rotation must be one of {ROTATIONS}, and '6d' needs head 'pose' or 'anchored'; "
                         f"got {cfg['rotation']!r} with head {cfg['head']!r}")
    if cfg["mode"] not in MODES:
        raise ValueError(f"mode must be 'self' (fully self-supervised), 'semi' (+ end poses) or 'supervised' "
                         f"(every frame's true pose: the capacity control), got {cfg['mode']!r}")
    for key in ("demos", "out"):
        if not cfg[key]:
            raise ValueError(f"{key} is required")
    h, w = cfg["input_size"]
    if h % 2 ** cfg["levels"] or w % 2 ** cfg["levels"]:
        raise ValueError(f"input_size {h}×{w} must be divisible by 2^levels = {2 ** cfg['levels']}")
    if not (cfg["epochs"] >= 1 and cfg["batch_size"] >= 1 and cfg["lr"] > 0):
        raise ValueError("epochs and batch_size must be ≥ 1 and lr > 0")
    if cfg["init"] not in INITS:
        raise ValueError(f"init must be 'motion' (start from the accumulated pair motions) or 'none', got {cfg['init']!r}")
    whole = lambda v, least: not isinstance(v, bool) and isinstance(v, int) and v >= least  # noqa: E731
    size = cfg["motion_size"]
    if size is not None and not (isinstance(size, (list, tuple)) and len(size) == 2 and all(whole(x, 8) for x in size)):
        raise ValueError(f"motion_size must be None (the input size) or [H, W], each an integer ≥ 8, got {size!r}")
    if cfg["init_epochs"] is not None and not whole(cfg["init_epochs"], 0):
        raise ValueError(f"init_epochs must be an integer ≥ 0 or None (every epoch), got {cfg['init_epochs']!r}")
    if isinstance(cfg["augment_deg"], bool) or not isinstance(cfg["augment_deg"], (int, float)) \
            or not 0 <= cfg["augment_deg"] <= 30:
        raise ValueError(f"augment_deg (the largest virtual camera rotation, degrees) must be in [0, 30], got {cfg['augment_deg']!r}")
    if cfg["lr_schedule"] not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule must be one of {LR_SCHEDULES}, got {cfg['lr_schedule']!r}")
    if not whole(cfg["init_steps"], 1):
        raise ValueError(f"init_steps must be an integer ≥ 1, got {cfg['init_steps']!r}")
    if isinstance(cfg["max_gap"], bool) or not isinstance(cfg["max_gap"], int) or cfg["max_gap"] < 1:
        raise ValueError(f"max_gap (frames between a pair's two frames, at most) must be an integer ≥ 1, got {cfg['max_gap']!r}")
    return cfg


def resized_frames(demos: Demonstrations, size: tuple[int, int]) -> tuple[list[dict], np.ndarray]:
    """Every demonstration's frames at ``size`` (RGB area-averaged, depth and mask nearest) and
    ``K`` scaled to it."""
    import cv2

    h, w = size
    H, W = demos.meta["size"]
    sx, sy = w / W, h / H
    K = demos.K.copy()
    K[0, 0], K[0, 1], K[1, 1] = K[0, 0] * sx, K[0, 1] * sx, K[1, 1] * sy
    K[0, 2], K[1, 2] = (K[0, 2] + 0.5) * sx - 0.5, (K[1, 2] + 0.5) * sy - 0.5
    moving = next(o["id"] for o in demos.meta["objects"] if o["moving"])
    out = []
    for d in demos.demos:
        rgb = np.stack([cv2.resize(np.asarray(f), (w, h), interpolation=cv2.INTER_AREA) for f in d.left])
        depth = np.stack([cv2.resize(np.asarray(f), (w, h), interpolation=cv2.INTER_NEAREST) for f in d.depth])
        mask = np.stack([cv2.resize(np.asarray(f), (w, h), interpolation=cv2.INTER_NEAREST) for f in d.mask]) == moving
        out.append({"rgb": rgb, "depth": depth, "mask": mask, "g_wc": d.g_wc, "wTo": np.asarray(d.object_poses)[:, 0]})
    return out, K


def _pairs(frames: list[dict], max_gap: int = 1) -> np.ndarray:
    """``(demo, t, t')`` of every pair ``t < t' ≤ t + max_gap`` whose two masks both have depth
    (``max_gap = 1``: the seed's consecutive frames)."""
    rows = []
    for k, f in enumerate(frames):
        ok = (f["mask"] & np.isfinite(f["depth"])).any((1, 2))
        rows += [(k, t, t + gap) for gap in range(1, max_gap + 1) for t in range(len(ok) - gap) if ok[t] and ok[t + gap]]
    if not rows:
        raise ValueError("no pair of frames shows the object with depth in both: nothing to train on")
    return np.array(rows)


def _batch(frames: list[dict], rows: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    pick = lambda key: torch.tensor(np.stack([frames[k][key][[t, t1]] for k, t, t1 in rows]))  # noqa: E731
    return pick("rgb"), pick("depth"), pick("mask")


def true_poses(frames: list[dict]) -> list[np.ndarray]:
    """Each demonstration's true ``cTo`` ``(N, 4, 4)`` (the supervised control and evaluation only)."""
    return [np.linalg.inv(f["g_wc"]) @ f["wTo"] for f in frames]


def _pair_poses(poses: list[np.ndarray], rows: np.ndarray) -> torch.Tensor:
    """``(B, 2, 4, 4)`` poses of both frames of each pair ``(demo, t, t')``."""
    return torch.tensor(np.stack([poses[k][[t, t1]] for k, t, t1 in rows]), dtype=torch.float32)


def motion_weights(poses: list[np.ndarray], rows: np.ndarray, metres_per_radian: float = 0.1, floor: float = 0.02) -> np.ndarray:
    """``pair_sampling="motion"``'s draw probability of each pair ``(demo, t, t')``: the rotation angle
    between its two frames' poses ``cTo`` plus its translation over ``metres_per_radian`` (a box's size:
    a turn and a slide weigh alike) plus ``floor``, so resting pairs are drawn still, less often."""
    a = np.stack([poses[k][t] for k, t, _ in rows])
    b = np.stack([poses[k][t1] for k, _, t1 in rows])
    angle = np.linalg.norm(g.so3_log(np.swapaxes(a[:, :3, :3], 1, 2) @ b[:, :3, :3]), axis=1)
    w = angle + np.linalg.norm(b[:, :3, 3] - a[:, :3, 3], axis=1) / metres_per_radian + floor
    return w / w.sum()


def motion_targets(run: Path, frames: list[dict], K: np.ndarray, steps: int, progress: bool, ends: bool = False) -> list[np.ndarray]:
    """``init="motion"``'s targets: every demonstration's poses from its accumulated pair motions
    (:func:`.relative_motion.motion_poses`, ``steps`` Adam steps per consecutive pair), computed
    once and kept in ``RUN/motion_poses.npz``; ``ends`` (the semi-supervised mode): with each
    demonstration's known first and last poses. The poses are camera-frame ``cTo``, whatever
    size ``frames`` were resized to."""
    from tqdm import tqdm

    from .relative_motion import motion_poses

    path = run / "motion_poses.npz"
    if path.is_file():
        with np.load(path) as z:
            return [z[f"demo_{k}"] for k in range(len(frames))]
    known = lambda f: (np.linalg.inv(f["g_wc"]) @ f["wTo"][[0, -1]]) if ends else None  # noqa: E731
    out = [motion_poses(f["rgb"], f["depth"], f["mask"], K, f["g_wc"], steps=steps, refine_steps=max(1, steps // 3), ends=known(f))
           for f in tqdm(frames, desc="pair motions", unit="demo", disable=not progress, leave=False)]
    buf = io.BytesIO()
    np.savez(buf, **{f"demo_{k}": p for k, p in enumerate(out)})
    write_bytes_atomic(path, buf.getvalue())
    return out


def supervised_loss(model: PoseUNet, rgb: torch.Tensor, depth: torch.Tensor, mask: torch.Tensor, true: torch.Tensor,
                    weights: LossWeights) -> torch.Tensor:
    """The supervised control's loss on a batch of pairs: :func:`.objective.pose_regression` of both frames."""
    return pose_regression(torch.stack([model(model.input_of(rgb[:, i], depth[:, i], mask[:, i])).g for i in (0, 1)], 1), true,
                           weights.target_rotation, weights.target_translation)


def _ends(frames: list[dict], model: PoseUNet, weight: float) -> KnownPoses:
    """The end frames of each demonstration (the semi-supervised mode's known poses)."""
    idx = [(k, t) for k, f in enumerate(frames) for t in (0, len(f["rgb"]) - 1)]
    pick = lambda key: torch.tensor(np.stack([frames[k][key][t] for k, t in idx]))  # noqa: E731
    g_wc = torch.tensor(np.stack([frames[k]["g_wc"] for k, _ in idx]), dtype=torch.float32)
    xi_w = torch.tensor(g.se3_log(np.stack([frames[k]["wTo"][t] for k, t in idx])), dtype=torch.float32)
    return KnownPoses(model.input_of(pick("rgb"), pick("depth"), pick("mask")), g_wc, xi_w, weight)


def build_model(cfg: Mapping, K: np.ndarray | None = None) -> PoseUNet:
    """The network of a run (its head starts at an object 1 m ahead of the camera, or at the mask's
    centroid); ``K`` at the input size, which the anchored head needs (a loaded run keeps its own)."""
    anchored = cfg.get("head", "twist") == "anchored"
    return PoseUNet(tuple(cfg["input_size"]), cfg["width"], cfg["levels"], cfg["hidden"], head=cfg.get("head", "twist"),
                    inputs=cfg.get("inputs", "rgbd"), K=(np.eye(3) if K is None else K) if anchored else None,
                    rotation=cfg.get("rotation", "vector"), crop=cfg.get("crop", 0))


def _fingerprint(demos: Demonstrations) -> dict:
    return {"task": demos.meta["task"], "frames": [d.info["frames"] for d in demos.demos], "size": demos.meta["size"],
            "seed": demos.meta["seed"]}


def train_se3(config: Mapping) -> Path:
    """Trains (or, with ``resume``, continues) the run ``config["out"]``; returns its folder."""
    cfg = resolve(config)
    resume, progress = bool(config.get("resume")), bool(config.get("progress", True))
    run = Path(cfg["out"])
    demos = load_demos(cfg["demos"])
    with output_lock(run):
        state = None
        if check_replaceable(run, "se3 run", overwrite=False) and (run / META).is_file():
            saved = read_json(run / META, f"{run} has no {META}", RunError)
            if not resume:
                raise RunError(f"{run} already holds an se3 run; pass resume=True (--resume) to continue it or choose another --out")
            same = lambda c: {k: v for k, v in c.items() if k != "epochs"}  # noqa: E731 (more epochs: the usual resume)
            # Runs from before these keys existed trained without them.
            old = {"augment_deg": 0.0, "lr_schedule": "constant", "inputs": "rgbd", "rotation": "vector", "crop": 0,
                   "pair_sampling": "uniform", **saved["config"]}
            old["weights"] = {"target_rotation": 0.1, "target_translation": 1.0, **old.get("weights", {})}
            # The run's own config where the caller leaves a key out (a default may have changed since); what it sets must match.
            cfg = resolve({**old, **{k: v for k, v in config.items() if k not in RUNTIME}})
            old = json.loads(json.dumps(resolve(old)))
            if same(old) != same(json.loads(json.dumps(cfg))):
                changed = sorted(k for k in same(cfg) if json.loads(json.dumps(cfg[k])) != old.get(k))
                raise RunError(f"{run} was trained with another config ({', '.join(changed)} differ); --resume continues a run "
                               "with the same one (only --epochs may change)")
            clear_stale_writes(run)
            if (run / "checkpoint.pt").is_file():
                state = load_pt(run / "checkpoint.pt", "se3-checkpoint")
        run.mkdir(parents=True, exist_ok=True)
        write_text_atomic(run / META, json.dumps({"format_version": FORMAT_VERSION, "mode": cfg["mode"], "config": cfg,
                                                  "demos": _fingerprint(demos)}, indent=2))
        _fit(cfg, run, demos, state, progress)
    return run


def _fit(cfg: dict, run: Path, demos: Demonstrations, state: dict | None, progress: bool) -> None:
    from tqdm import tqdm

    torch.manual_seed(cfg["seed"])
    frames, K = resized_frames(demos, tuple(cfg["input_size"]))
    pairs = _pairs(frames, cfg["max_gap"])
    model = build_model(cfg, K)
    opt = torch.optim.Adam(model.parameters(), cfg["lr"])
    weights = LossWeights(**cfg["weights"])
    ends = _ends(frames, model, cfg["bench_weight"]) if cfg["mode"] == "semi" else None
    targets = true_poses(frames) if cfg["mode"] == "supervised" else None
    start_epochs = cfg["epochs"] if cfg["init_epochs"] is None else cfg["init_epochs"]
    if targets is None and cfg["init"] == "motion" and start_epochs:
        size = tuple(cfg["motion_size"] or cfg["input_size"])
        at = (frames, K) if size == tuple(cfg["input_size"]) else resized_frames(demos, size)
        targets = motion_targets(run, *at, cfg["init_steps"], progress, ends=cfg["mode"] == "semi")
    draw = motion_weights(targets, pairs) if cfg["pair_sampling"] == "motion" else None
    history, start = [], 0
    if state is not None:
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        history, start = state["history"], state["epoch"]
        torch.set_rng_state(state["torch_rng"])
    Kt = torch.tensor(K)
    for epoch in range(start, cfg["epochs"]):
        t0 = time.perf_counter()
        if cfg["lr_schedule"] == "cosine":
            for group in opt.param_groups:
                group["lr"] = cfg["lr"] * 0.5 * (1 + math.cos(math.pi * epoch / cfg["epochs"]))
        rng = np.random.default_rng([cfg["seed"], epoch])
        count = cfg["pairs_per_epoch"] or len(pairs)
        order = rng.permutation(len(pairs))[:count] if draw is None else rng.choice(len(pairs), size=count, p=draw)
        model.train()
        sums: dict[str, float] = {}
        steps = range(0, len(order), cfg["batch_size"])
        for a in tqdm(steps, desc=f"se3 epoch {epoch + 1}/{cfg['epochs']}", unit="batch", disable=not progress, leave=False):
            rows = pairs[order[a : a + cfg["batch_size"]]]
            rgb, depth, mask = _batch(frames, rows)
            if cfg["mode"] == "supervised":
                loss = supervised_loss(model, rgb, depth, mask, _pair_poses(targets, rows), weights)
                parts = {"supervised": float(loss.detach()), "total": float(loss.detach())}
            elif targets is not None and epoch < start_epochs:
                # The motion start: the poses regressed onto the accumulated motions while the decoder
                # learns its RGB and completed depth (label-free), so the warp has a depth when the motion terms start.
                decoder_only = dataclasses.replace(weights, photo=0.0, consis=0.0, volume=0.0)
                goal = _pair_poses(targets, rows)
                if cfg["augment_deg"]:
                    rgb, depth, mask, goal = rotate_views(rgb, depth, mask, goal, K, random_rotations(rng, len(rows), cfg["augment_deg"]))
                # No end-pose term here: the semi-supervised targets already hold those poses, and fitting the six end
                # frames on their own beside them kept the other frames off their targets (docs/guide/demos.md).
                loss, parts = siamese_loss(model, rgb, depth, mask, Kt, decoder_only, cfg["warp_depth"], goal)
            else:
                loss, parts = siamese_loss(model, rgb, depth, mask, Kt, weights, cfg["warp_depth"], known=ends)
            if not torch.isfinite(loss):
                raise RunError(f"the loss became {float(loss)} at epoch {epoch + 1}; lower lr (now {cfg['lr']}) or the weights")
            opt.zero_grad()
            loss.backward()
            opt.step()
            for key, v in parts.items():
                sums[key] = sums.get(key, 0.0) + v
        history.append({"epoch": epoch + 1, **{k: v / len(steps) for k, v in sums.items()}, "time": time.perf_counter() - t0})
        save_atomic({"kind": "se3-checkpoint", "format_version": 1, "model": model.state_dict(), "optimizer": opt.state_dict(),
                     "epoch": epoch + 1, "history": history, "torch_rng": torch.get_rng_state()}, run / "checkpoint.pt")
        _write_metrics(run, history)
    save_atomic({"kind": "se3-model", "format_version": 1, "model": model.state_dict()}, run / "model.pt")


def _write_metrics(run: Path, history: list[dict]) -> None:
    # An init="motion" run's first epochs have other terms than its later ones: every column, blank where absent.
    terms = dict.fromkeys(k for h in history for k in h if k not in ("epoch", "time", "total"))
    keys = ["epoch", "total", *terms, "time"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(keys)
    for h in history:
        w.writerow([h["epoch"]] + [f"{h[k]:.6g}" if k in h else "" for k in keys[1:]])
    write_text_atomic(run / "metrics.csv", buf.getvalue())


def load_se3_run(run: str | os.PathLike) -> tuple[dict, PoseUNet]:
    """``(se3.json, the trained network in eval mode)``."""
    run = Path(run)
    meta = read_json(run / META, f"{run} is not an se3 run ({META} not found)", RunError)
    if meta.get("format_version") != FORMAT_VERSION:
        raise RunError(f"{run / META}: format_version {meta.get('format_version')!r} is not supported")
    path = run / "model.pt" if (run / "model.pt").is_file() else run / "checkpoint.pt"
    if not path.is_file():
        raise FileNotFoundError(f"{run} has no weights yet: train it for at least one epoch")
    state = load_pt(path, "se3-model" if path.name == "model.pt" else "se3-checkpoint")
    model = build_model(meta["config"])
    model.load_state_dict(state["model"])
    return meta, model.eval()


def predict(model: PoseUNet, frames: dict, batch: int = 32) -> np.ndarray:
    """``(N, 6)`` twists ``ξ̂^c`` of a demonstration's resized frames."""
    out = []
    with torch.no_grad():
        for a in range(0, len(frames["rgb"]), batch):
            x = model.input_of(*(torch.tensor(frames[key][a : a + batch]) for key in ("rgb", "depth", "mask")))
            out.append(model(x).xi.double().numpy())
    return np.concatenate(out)


def rms_errors(estimated: np.ndarray, true: np.ndarray) -> tuple[float, float]:
    """``(E_pos m, E_ori rad)``: the RMS position and rotation-angle errors of ``(N, 4, 4)`` world poses."""
    e_pos = np.linalg.norm(estimated[:, :3, 3] - true[:, :3, 3], axis=1)
    e_ori = np.linalg.norm(g.so3_log(np.swapaxes(true[:, :3, :3], 1, 2) @ estimated[:, :3, :3]), axis=1)
    return float(math.sqrt((e_pos**2).mean())), float(math.sqrt((e_ori**2).mean()))
