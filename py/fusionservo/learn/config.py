"""Training configurations: every key with the ``paper`` preset's value, the presets, and the
checks that turn a user's dict into a full, validated config (see :mod:`fusionservo.learn.train`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

#: Version of the run folder (``config.json``, ``.pt`` files) a config belongs to.
FORMAT_VERSION = 1
#: Channels of the two RGB images at the front of every fused input (I1 = desired, I2 = current).
IMAGE_CHANNELS = 6
INPUT_NORMS = ("zscore", "zerocenter", "none")

#: Every config key with the ``paper`` preset's value.
DEFAULTS: dict = {
    "data": None,  # dataset folder (required)
    "out": None,  # run folder (required)
    "preset": "paper",
    "maps": [],  # stored map names fused after the images, e.g. ["surf"], ["moments-tahri@960o"]; [] = no fusion
    "use_images": True,  # False: the maps alone (seed 001 Fig. 5, top)
    "stage1_run": None,  # run of a maps-only network whose first layer initializes the map channels (Fig. 5)
    "init_run": None,  # run whose best network (weights, normalization, label scale) this run fine-tunes (DAgger)
    "arch": "resnet18",
    "pretrained": None,  # local torchvision-format state dict of the RGB network
    "input_size": 227,
    "dropout": None,  # override of the architecture's dropout
    "seed": 0,
    "epochs": 100,
    "batch_size": 256,  # per device
    "lr": 1e-4,
    "lr_drop_factor": 0.1,  # None: constant learning rate
    "lr_drop_period": 30,
    "weight_decay": 1e-3,
    "patience": 10,  # None: no early stopping
    "train_pairs_per_epoch": None,  # None: all training pairs every epoch (with train_source "fresh": required)
    "train_source": "dataset",  # dataset: the stored training pairs | fresh: new pose pairs rendered every epoch
    "fresh_scales": None,  # displacement scales (×σ) of fresh pairs; None: data.fresh_pairs.DEFAULT_SCALES
    "fresh_scenes": None,  # photographs (builtin:NAME or files) fresh pairs are rendered from; None: the dataset's
    "fresh_states": None,  # .npz of (desired, current) world poses added to every epoch's fresh pairs (DAgger states)
    "val_pairs": None,  # None: the whole validation split
    "eval_pairs": None,  # default of evaluate(); None: the whole split
    "lam": None,  # label-law gain; None: the dataset's
    "input_norm": "zscore",
    "norm_pairs": 512,
    "standardize_labels": True,
    "workers": 8,
    "device": "auto",  # auto | cpu | cuda
    "amp": "auto",  # auto (CUDA only) | off | bf16 (also on CPU: AMX/AVX-512 bf16)
    "channels_last": "auto",  # auto (CUDA only) | off | on
    "deterministic": "auto",  # auto (CPU: on, CUDA: off) | on | off
}

PRESETS: dict[str, dict] = {
    "paper": {},
    "paper-alexnet": {"arch": "alexnet", "batch_size": 64, "lr_drop_factor": None, "lr_drop_period": None,
                      "weight_decay": 1e-4, "patience": None},
    "cpu": {"input_size": 112, "train_pairs_per_epoch": 2000, "val_pairs": 400, "eval_pairs": 2000, "epochs": 10,
            "batch_size": 32, "lr": 1e-3, "lr_drop_period": 7, "workers": 0},
    "servo": {"arch": "resnet18-quarter", "input_size": 96, "train_source": "fresh", "train_pairs_per_epoch": 6400,
              "val_pairs": 400, "eval_pairs": 2000, "epochs": 10, "batch_size": 32, "lr": 1e-3, "lr_drop_period": 8,
              "workers": 0},
}

#: What each preset changes relative to ``paper``, in words (copied into config.json).
PRESET_NOTES = {
    "paper": ["seed 000 Table 1 exactly",
              "L2 as coupled weight decay on convolution and linear weights only (MATLAB BiasL2Factor 0); "
              "the last incomplete mini-batch of an epoch dropped (as MATLAB's trainNetwork)"],
    "paper-alexnet": ["seed 001 §4.1: AlexNet, batch 64, Adam lr 1e-4, 100 epochs, RMSE loss",
                      "unstated in seed 001, MATLAB trainingOptions defaults: constant learning rate, L2 1e-4, no early stopping"],
    "cpu": ["input resized to 112×112 inside the network (paper: 227)",
            "2000 training pairs drawn afresh each epoch, seeded by (seed, epoch) (paper: all)",
            "validation on the first 400 validation pairs (paper: all)",
            "10 epochs (paper: 100)", "mini-batch 32 (paper: 256 per device)",
            "learning rate 1e-3 dropped ×0.1 after 7 epochs (paper: 1e-4, ×0.1 every 30)",
            "0 data-loader workers; evaluation on the first 2000 test pairs"],
    "servo": ["for closed-loop servoing on a 2-core CPU, ≤ 20 minutes (issue 11)",
              "resnet18-quarter: ResNet-18's layout at quarter width, from scratch (paper: ResNet-18)",
              "input resized to 96×96 inside the network (paper: 227)",
              "6400 fresh pose pairs rendered every epoch (data.fresh_pairs: current = desired·T(s·δ), s from "
              "DEFAULT_SCALES incl. 0) instead of the stored pairs; validation on the first 400 stored validation pairs",
              "10 epochs (paper: 100)", "mini-batch 32 (paper: 256 per device)",
              "learning rate 1e-3 dropped ×0.1 after 8 epochs (paper: 1e-4, ×0.1 every 30)",
              "0 data-loader workers (the next chunk of pairs renders in a thread); evaluation on the first 2000 test pairs"],
}

#: Keys read by train() that are not part of a run's identity.
RUNTIME_KEYS = ("resume", "progress", "allow_dataset_change")


def resolve_config(config: Mapping) -> dict:
    """The full config: the preset's defaults overridden by ``config``, validated."""
    unknown = sorted(set(config) - set(DEFAULTS) - set(RUNTIME_KEYS))
    if unknown:
        raise ValueError(f"unknown config keys {unknown}; known keys: {sorted(DEFAULTS)}")
    preset = config.get("preset", DEFAULTS["preset"])
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; expected one of {tuple(PRESETS)}")
    cfg = {**DEFAULTS, **PRESETS[preset], **{k: v for k, v in config.items() if k not in RUNTIME_KEYS}}
    cfg["maps"] = parse_maps(cfg["maps"])
    for key in ("data", "out"):
        if not cfg[key]:
            raise ValueError(f"config needs {key!r} (the {'dataset' if key == 'data' else 'run'} folder)")
    # Absolute paths: the run folder can then be evaluated or resumed from any working directory.
    for key in ("data", "out", "pretrained", "stage1_run", "init_run", "fresh_states"):
        cfg[key] = None if cfg[key] is None else str(Path(cfg[key]).expanduser().resolve())
    if cfg["pretrained"] is not None and not Path(cfg["pretrained"]).is_file():
        raise FileNotFoundError(f"pretrained weights not found: {cfg['pretrained']} (a local torchvision-format "
                                "state dict; nothing is downloaded)")
    _check_int(cfg, "epochs", 1)
    _check_int(cfg, "batch_size", 1)
    _check_int(cfg, "seed", 0)
    _check_int(cfg, "workers", 0)
    _check_int(cfg, "norm_pairs", 1)
    _check_int(cfg, "input_size", 1)
    for key in ("patience", "lr_drop_period", "train_pairs_per_epoch", "val_pairs", "eval_pairs"):
        if cfg[key] is not None:
            _check_int(cfg, key, 1)
    if not (isinstance(cfg["lr"], (int, float)) and cfg["lr"] > 0):
        raise ValueError(f"lr must be > 0, got {cfg['lr']!r}")
    if not (isinstance(cfg["weight_decay"], (int, float)) and cfg["weight_decay"] >= 0):
        raise ValueError(f"weight_decay must be ≥ 0, got {cfg['weight_decay']!r}")
    if (cfg["lr_drop_factor"] is None) != (cfg["lr_drop_period"] is None):
        raise ValueError("lr_drop_factor and lr_drop_period must both be set (piecewise schedule) or both None (constant)")
    if cfg["lr_drop_factor"] is not None and not 0 < cfg["lr_drop_factor"] <= 1:
        raise ValueError(f"lr_drop_factor must be in (0, 1], got {cfg['lr_drop_factor']}")
    if cfg["input_norm"] not in INPUT_NORMS:
        raise ValueError(f"input_norm must be one of {INPUT_NORMS}, got {cfg['input_norm']!r}")
    for key, allowed in (("device", ("auto", "cpu", "cuda")), ("amp", ("auto", "off", "bf16")),
                         ("channels_last", ("auto", "off", "on")), ("train_source", ("dataset", "fresh")), ("deterministic", ("auto", "on", "off"))):
        if cfg[key] not in allowed:
            raise ValueError(f"{key} must be one of {allowed}, got {cfg[key]!r}")
    if cfg["train_source"] == "fresh" and cfg["train_pairs_per_epoch"] is None:
        raise ValueError("train_source 'fresh' needs train_pairs_per_epoch (pairs rendered per epoch)")
    if cfg["fresh_states"] is not None and not Path(cfg["fresh_states"]).is_file():
        raise FileNotFoundError(f"fresh_states not found: {cfg['fresh_states']} (an .npz with desired and current poses)")
    if cfg["init_run"] is not None and (cfg["pretrained"] is not None or cfg["stage1_run"] is not None):
        raise ValueError("init_run initializes the whole network: it excludes pretrained and stage1_run")
    for key in ("fresh_scales", "fresh_scenes", "fresh_states"):
        if cfg[key] is not None and cfg["train_source"] != "fresh":
            raise ValueError(f"{key} applies to train_source 'fresh' only")
    if cfg["fresh_scenes"] is not None and (isinstance(cfg["fresh_scenes"], str) or not cfg["fresh_scenes"]):
        raise ValueError(f"fresh_scenes must be a non-empty list of scenes (builtin:NAME or image files), got {cfg['fresh_scenes']!r}")
    if not cfg["use_images"] and not cfg["maps"]:
        raise ValueError("use_images=False (maps alone, seed 001 Fig. 5 top) needs at least one map")
    if cfg["stage1_run"] is not None and not (cfg["use_images"] and cfg["maps"]):
        raise ValueError("stage1_run initializes the map channels of a network that sees images and maps")
    return cfg


def _check_int(cfg: dict, key: str, low: int) -> None:
    v = cfg[key]
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
        raise ValueError(f"{key} must be an integer ≥ {low}, got {v!r}")
    cfg[key] = int(v)


def parse_maps(maps: str | Sequence[str] | None) -> list[str]:
    """Map names (``KIND`` or ``KIND@VARIANT``) from ``"none"``, ``"surf"``, ``"surf,seg"`` or a list; ``[]`` means no fusion."""
    if maps is None:
        return []
    if isinstance(maps, str):
        maps = [] if maps.strip().lower() in ("", "none") else [m.strip() for m in maps.split(",")]
    maps = list(maps)
    if any(not isinstance(m, str) or not m for m in maps) or len(set(maps)) != len(maps):
        raise ValueError(f"maps must be distinct map names (KIND or KIND@VARIANT), got {maps!r}")
    return maps
