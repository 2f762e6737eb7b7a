"""Training of the early-fusion networks (seed 000 §4.1, Table 1; seed 001 §4.1).

``train(config) -> Path`` trains one network and returns its run folder. ``config`` is a dict;
``preset`` picks the defaults and every other key overrides them (:data:`DEFAULTS` lists them all).

Presets:

- ``paper`` — seed 000 Table 1 exactly: ResNet-18, Adam, initial learning rate 1e-4 dropped ×0.1
  every 30 epochs (piecewise), L2 regularization 1e-3, mini-batch 256 per device (global batch
  256 × devices), 100 epochs, validation once per epoch (every #samples/batch iterations),
  early-stopping patience 10, RMSE loss, 227×227 input. L2 is applied as coupled weight decay to
  the convolution and linear weights only (MATLAB's ``BiasL2Factor = 0``); the last incomplete
  mini-batch of an epoch is dropped (MATLAB's ``trainNetwork`` does the same).
- ``paper-alexnet`` — seed 001 §4.1: AlexNet, Adam, learning rate 1e-4, mini-batch 64, 100 epochs,
  RMSE loss, 227×227. Seed 001 states nothing else; the rest are the MATLAB ``trainingOptions``
  defaults its wording points to: constant learning rate, L2 1e-4, no early stopping.
- ``cpu`` — for a 2-core machine, ≤ 15 minutes for ResNet-18 and still learning. Relative to
  ``paper`` it changes exactly: input resized to 112×112 inside the network (dataset images stay
  as they are); 2,000 training pairs drawn afresh each epoch (seeded by seed and epoch) instead of
  all; validation on the first 400 validation pairs; 10 epochs; mini-batch 32; learning rate 1e-3
  (the network starts from scratch, nothing is downloaded), dropped ×0.1 after 7 epochs; 0 loader
  workers; evaluation later uses the first 2,000 test pairs. Same optimizer, L2, patience, loss.

Common to all presets (recorded in ``RUN/config.json``): the labels are standardized with the
training split's per-channel mean and std — the loss is the RMSE of ``(v − mean)/std`` over the
batch and the 6 channels — and the network's output layer multiplies by std and adds mean again
(buffers of :class:`~fusionservo.models.FusionNet`), so every saved or exported model outputs m/s
and rad/s. The inputs are normalized per channel with the mean and std of the first
``norm_pairs`` training pairs (seed 001 §3: "the mean updated on each input channel"; the std as
well, as torchvision's weights expect unit-variance inputs).

Run folder (``format_version`` 1): ``config.json`` (full config, derived facts, seeds), ``checkpoint.pt``
(everything needed to resume, written atomically after every epoch), ``best.pt`` (the weights with
the lowest validation loss), ``metrics.csv`` (``epoch, train_loss, val_loss, lr, time``; losses
in standardized units), ``summary.json``. Every ``.pt`` file holds only tensors, dicts, lists and
numbers and loads with ``torch.load(..., weights_only=True)``.

Several devices: launch with ``torchrun --nproc_per_node N -m fusionservo.train CONFIG.json``
(or ``torchrun … -m fusionservo.cli train …``); multi-node the same way with torchrun's
rendezvous flags and a run folder on a shared file system. Each process takes one device and a
``DistributedSampler`` shard; rank 0 writes every file; batch-norm statistics stay per device. The
loss of each process is scaled so that the averaged gradient is that of the RMSE over the global
batch. On CUDA, mixed precision (bf16 where supported, else fp16 with loss scaling) and
channels-last are used; on CPU neither, and deterministic algorithms are on.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import platform
import random
import sys
import time
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler, Subset
from torch.utils.data import Dataset as TorchDataset

from . import __version__
from ._validate import read_json
from .dataset import load as load_dataset
from .models import FusionNet, build, file_sha256, transfer_map_filters
from .maps.store import record_name
from .torch_data import PairDataset

FORMAT_VERSION = 1
#: Output channels, in the order of every table and file.
CHANNELS = ("vx", "vy", "vz", "wx", "wy", "wz")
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
    "train_pairs_per_epoch": None,  # None: all training pairs every epoch
    "val_pairs": None,  # None: the whole validation split
    "eval_pairs": None,  # default of evaluate(); None: the whole split
    "lam": None,  # label-law gain; None: the dataset's
    "input_norm": "zscore",
    "norm_pairs": 512,
    "standardize_labels": True,
    "workers": 8,
    "device": "auto",  # auto | cpu | cuda
    "amp": "auto",  # auto (CUDA only) | off
    "channels_last": "auto",  # auto (CUDA only) | off
    "deterministic": "auto",  # auto (CPU: on, CUDA: off) | on | off
}

PRESETS: dict[str, dict] = {
    "paper": {},
    "paper-alexnet": {"arch": "alexnet", "batch_size": 64, "lr_drop_factor": None, "lr_drop_period": None,
                      "weight_decay": 1e-4, "patience": None},
    "cpu": {"input_size": 112, "train_pairs_per_epoch": 2000, "val_pairs": 400, "eval_pairs": 2000, "epochs": 10,
            "batch_size": 32, "lr": 1e-3, "lr_drop_period": 7, "workers": 0},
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
}

#: Keys read by train() that are not part of a run's identity.
RUNTIME_KEYS = ("resume", "progress")


class RunError(ValueError):
    """A run folder, checkpoint or configuration that cannot be used as asked."""


# ----------------------------------------------------------------------------- files


def write_text_atomic(path: Path, text: str) -> None:
    """Writes ``text`` to ``path`` through a temporary file and ``os.replace``."""
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_json_atomic(path: Path, obj: object) -> None:
    """JSON version of :func:`write_text_atomic`."""
    write_text_atomic(path, json.dumps(obj, indent=2) + "\n")


def save_atomic(obj: dict, path: Path) -> None:
    """``torch.save`` through a temporary file and ``os.replace``: a reader never sees half a file."""
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_pt(path: Path, kind: str) -> dict:
    """A weights-only ``.pt`` file written by this module, with a clear error if corrupt or foreign."""
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, bad pickle, foreign object: all unusable
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise RunError(f"{path} is corrupt or truncated ({type(e).__name__}: {first[:200]}); "
                       "delete it to start again or restore it from a copy") from None
    if not isinstance(obj, dict) or obj.get("kind") != kind or obj.get("format_version") != FORMAT_VERSION:
        raise RunError(f"{path} is not a fusionservo {kind} file of format_version {FORMAT_VERSION}")
    return obj


# ----------------------------------------------------------------------------- config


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
    for key in ("data", "out", "pretrained", "stage1_run"):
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
    for key, allowed in (("device", ("auto", "cpu", "cuda")), ("amp", ("auto", "off")),
                         ("channels_last", ("auto", "off")), ("deterministic", ("auto", "on", "off"))):
        if cfg[key] not in allowed:
            raise ValueError(f"{key} must be one of {allowed}, got {cfg[key]!r}")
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


# ----------------------------------------------------------------------------- data


class _MapsOnly(TorchDataset):
    """A :class:`PairDataset` without its image channels: the maps alone (seed 001 Fig. 5, top)."""

    def __init__(self, pairs: PairDataset):
        self.pairs = pairs
        self.labels = pairs.labels
        self.channels = pairs.channels - IMAGE_CHANNELS

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, k: int):
        x, y = self.pairs[k]
        return x[IMAGE_CHANNELS:], y


def open_pairs(cfg: Mapping, split: str, indices: np.ndarray | None = None, dataset=None) -> TorchDataset:
    """The ``(input, label)`` pairs of ``split`` as the run described by ``cfg`` sees them.

    ``dataset``: a loaded :class:`~fusionservo.dataset.Dataset` (default: the run's ``cfg["data"]``).
    """
    ds = dataset if dataset is not None else load_dataset(cfg["data"])
    extra = {"maps": tuple(cfg["maps"])} if cfg["maps"] else {}
    pairs = PairDataset(ds, split, lam=cfg["lam"], indices=indices, **extra)
    return pairs if cfg["use_images"] else _MapsOnly(pairs)


def _map_specs(ds, kinds: Sequence[str]) -> list[dict]:
    from .maps import load_maps

    specs = []
    for kind in kinds:
        meta = load_maps(ds, kind).meta
        specs.append({k: meta[k] for k in ("name", "kind", "params", "channels") if k in meta}
                     | ({"normalization": meta["normalization"]} if meta.get("normalization") else {}))
    return specs


def channel_order(map_specs: Sequence[Mapping], use_images: bool = True) -> list[str]:
    """Names of the input channels: ``I1.R … I2.B`` then ``A1.<kind>[i]…`` then ``A2.<kind>[i]…``.

    I1 is the desired image and I2 the current one (:mod:`fusionservo.torch_data`); A1 are the
    maps of I1 and A2 those of I2, each in the order of ``map_specs``.
    """
    names = [f"I{i}.{c}" for i in (1, 2) for c in "RGB"] if use_images else []
    for a in (1, 2):
        for spec in map_specs:
            n = int(spec["channels"])
            names += [f"A{a}.{record_name(spec)}" + (f"[{i}]" if n > 1 else "") for i in range(n)]
    return names


def _dataset_record(ds) -> dict:
    return {"root": str(Path(ds.root).resolve()), "n_images": ds.n_images, "image_size": list(ds.image_size),
            "seed": ds.meta["seed"], "lambda": ds.lam, "split_mode": ds.meta["splits"]["mode"],
            "pairs": ds.meta["splits"]["pairs"]}


def _input_statistics(data: TorchDataset, n: int, mode: str) -> tuple[list[float], list[float]]:
    c = data.channels
    if mode == "none":
        return [0.0] * c, [1.0] * c
    s = torch.zeros(c, dtype=torch.float64)
    s2 = torch.zeros(c, dtype=torch.float64)
    count = 0
    loader = DataLoader(Subset(data, range(min(n, len(data)))), batch_size=32, shuffle=False)
    for x, _ in loader:
        x = x.double()
        s += x.sum(dim=(0, 2, 3))
        s2 += (x * x).sum(dim=(0, 2, 3))
        count += x.shape[0] * x.shape[2] * x.shape[3]
    mean = s / count
    std = (s2 / count - mean * mean).clamp_min(0).sqrt()
    # A constant channel (e.g. a map with no points in the sample) keeps unit scale.
    std = torch.where(std < 1e-6, torch.ones_like(std), std)
    if mode == "zerocenter":
        std = torch.ones_like(std)
    return mean.tolist(), std.tolist()


def _label_statistics(labels: np.ndarray, enabled: bool) -> tuple[list[float], list[float]]:
    if not enabled:
        return [0.0] * 6, [1.0] * 6
    mean = labels.astype(np.float64).mean(axis=0)
    std = labels.astype(np.float64).std(axis=0)
    std = np.where(std > 0, std, 1.0)
    return mean.tolist(), std.tolist()


def epoch_subset(n: int, per_epoch: int | None, seed: int, epoch: int) -> np.ndarray | None:
    """Indices of the training pairs used in ``epoch`` (sorted), or ``None`` for all of them."""
    if per_epoch is None or per_epoch >= n:
        return None
    return np.sort(np.random.default_rng([seed, epoch, 1]).choice(n, per_epoch, replace=False))


# ----------------------------------------------------------------------------- model


def model_from_derived(cfg: Mapping, derived: Mapping, pretrained: str | None = None) -> FusionNet:
    """The network a run trains (weights random or from ``pretrained``; buffers at identity)."""
    return build(cfg["arch"], derived["in_channels"], pretrained, cfg["input_size"], derived["rgb_images"], cfg["dropout"])


def read_run(run: str | os.PathLike) -> dict:
    """The parsed ``config.json`` of a run folder, with clear errors for a missing or foreign folder."""
    run = Path(run)
    if not run.is_dir():
        raise FileNotFoundError(f"run folder not found: {run}")
    path = run / "config.json"
    meta = read_json(path, f"{run} is not a training run: config.json not found", RunError)
    if meta.get("kind") != "fusionservo-run" or meta.get("format_version") != FORMAT_VERSION:
        raise RunError(f"{path} is not a fusionservo run of format_version {FORMAT_VERSION}")
    return meta


def load_run(run: str | os.PathLike, which: str = "best") -> tuple[dict, FusionNet]:
    """``(config.json contents, network in eval mode)`` of a run; ``which``: ``best`` or ``last``."""
    meta = read_run(run)
    path = Path(run) / ("best.pt" if which == "best" else "checkpoint.pt")
    if not path.is_file():
        raise FileNotFoundError(f"{run} has no {path.name} yet: train it for at least one epoch")
    state = load_pt(path, "model" if which == "best" else "checkpoint")
    model = model_from_derived(meta["config"], meta["derived"])
    try:
        model.load_state_dict(state["model"], strict=True)
    except RuntimeError as e:
        raise RunError(f"{path} does not fit the network in {run}/config.json: {' '.join(str(e).split())[:300]}") from None
    return meta, model.eval()


# ----------------------------------------------------------------------------- distributed


def dist_env() -> tuple[int, int, int]:
    """``(rank, world size, local rank)`` from torchrun's environment (``(0, 1, 0)`` without it)."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", 0))
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0))


def _rmse_loss(err: torch.Tensor, world: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(loss to backpropagate, RMSE of the global batch)`` for standardized errors ``err`` (B, 6).

    One process: the loss is the batch RMSE itself. Several: each process's loss is scaled so
    that DDP's gradient average equals the gradient of the RMSE over the global batch — the
    square root does not commute with averaging, so per-process RMSEs would not.
    """
    mse = err.pow(2).mean()
    if world == 1:
        rmse = mse.sqrt()
        return rmse, rmse.detach()
    n = float(err.shape[0])
    stats = torch.stack([mse.detach().double() * n, torch.tensor(n, device=err.device, dtype=torch.float64)])
    dist.all_reduce(stats)
    rmse = (stats[0] / stats[1]).sqrt().clamp_min(1e-12)
    loss = mse * float(world * n / stats[1]) / (2 * rmse.float())
    return loss, rmse.float()


# ----------------------------------------------------------------------------- RNG


def _rng_state(cuda: bool) -> dict:
    keys, pos, has_gauss, gauss = np.random.get_state()[1:]
    version, state, extra = random.getstate()
    return {"torch": torch.get_rng_state(), "cuda": torch.cuda.get_rng_state_all() if cuda else [],
            "numpy": {"keys": torch.from_numpy(np.asarray(keys, np.int64)), "pos": int(pos),
                      "has_gauss": int(has_gauss), "gauss": float(gauss)},
            "python": [int(version), [int(v) for v in state], extra]}


def _set_rng_state(s: Mapping, cuda: bool) -> None:
    torch.set_rng_state(s["torch"])
    if cuda and s["cuda"]:
        torch.cuda.set_rng_state_all(s["cuda"])
    n = s["numpy"]
    np.random.set_state(("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    version, state, extra = s["python"]
    random.setstate((version, tuple(state), extra))


# ----------------------------------------------------------------------------- training


def _check_resume(saved: Mapping, cfg: Mapping, run: Path) -> None:
    diff = sorted(k for k in cfg if k not in ("epochs", "out") and saved.get(k) != cfg[k])
    if diff:
        shown = ", ".join(f"{k}: run has {saved.get(k)!r}, asked {cfg[k]!r}" for k in diff)
        raise RunError(f"cannot resume {run} with another configuration ({shown}); only epochs may change")


def _derive(cfg: dict, ds) -> dict:
    """Facts that follow from the config and the dataset, fixed for the life of a run."""
    specs = _map_specs(ds, cfg["maps"]) if cfg["maps"] else []
    map_channels = sum(int(s["channels"]) for s in specs)
    in_channels = (IMAGE_CHANNELS if cfg["use_images"] else 0) + 2 * map_channels
    init: dict = {"mode": "pretrained" if cfg["pretrained"] else "scratch"}
    if cfg["pretrained"]:
        init.update(path=cfg["pretrained"], sha256=file_sha256(cfg["pretrained"]))
    if cfg["stage1_run"]:
        init["map_channels_from"] = cfg["stage1_run"]
    return {"in_channels": in_channels, "rgb_images": 2 if cfg["use_images"] else 0, "map_specs": specs,
            "channel_order": channel_order(specs, cfg["use_images"]), "init": init, "dataset": _dataset_record(ds)}


def _transfer_stage1(model: FusionNet, cfg: Mapping) -> None:
    meta, stage1 = load_run(cfg["stage1_run"])
    if meta["derived"]["rgb_images"] != 0:
        raise RunError(f"stage1_run {cfg['stage1_run']} saw the images too; it must be a maps-only run (use_images=False)")
    if meta["config"]["maps"] != cfg["maps"] or meta["config"]["arch"] != cfg["arch"]:
        raise RunError(f"stage1_run {cfg['stage1_run']} was trained on maps {meta['config']['maps']} with "
                       f"{meta['config']['arch']}; this run uses maps {cfg['maps']} with {cfg['arch']}")
    transfer_map_filters(stage1.backbone, model.backbone, IMAGE_CHANNELS)


def _decay_groups(model: nn.Module, weight_decay: float) -> list[dict]:
    # L2 on convolution and linear weights only (MATLAB: BiasL2Factor 0); biases and norms none.
    decay = [p for p in model.parameters() if p.ndim > 1]
    rest = [p for p in model.parameters() if p.ndim <= 1]
    return [{"params": decay, "weight_decay": weight_decay}, {"params": rest, "weight_decay": 0.0}]


def _write_metrics(run: Path, history: Sequence[Mapping]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["epoch", "train_loss", "val_loss", "lr", "time"])
    for h in history:
        w.writerow([h["epoch"], f"{h['train_loss']:.8g}", f"{h['val_loss']:.8g}", f"{h['lr']:.8g}", f"{h['time']:.3f}"])
    write_text_atomic(run / "metrics.csv", buf.getvalue())


@torch.no_grad()
def _validate(net: FusionNet, data: TorchDataset, rank: int, world: int, batch_size: int, device: torch.device,
              channels_last: bool, autocast) -> float:
    net.eval()
    shard = Subset(data, range(rank, len(data), world))
    loader = DataLoader(shard, batch_size=batch_size, shuffle=False)
    total = torch.zeros(2, dtype=torch.float64, device=device)
    for x, y in loader:
        x, y = x.to(device), y.to(device)
        if channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        with autocast():
            out = net(x, standardized=True).float()
        err = out - (y - net.label_mean) / net.label_std
        total += torch.stack([err.double().pow(2).sum(), torch.tensor(float(err.numel()), device=device, dtype=torch.float64)])
    if world > 1:
        dist.all_reduce(total)
    return float((total[0] / total[1]).sqrt())


def train(config: Mapping) -> Path:
    """Trains the network ``config`` describes and returns its run folder (see the module docstring).

    ``config["resume"]`` (default False) continues a run from its last checkpoint — model,
    optimizer, scheduler, loss scaler, every RNG, epoch, best validation loss and early-stopping
    counter — so that the result equals an uninterrupted run; only ``epochs`` may differ from
    the stored config. ``config["progress"]`` (default True) shows tqdm bars on rank 0.
    """
    resume = bool(config.get("resume", False))
    progress = bool(config.get("progress", True))
    cfg = resolve_config(config)
    run = Path(cfg["out"])
    rank, world, local_rank = dist_env()
    own_group = False
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() and cfg["device"] != "cpu" else "gloo")
        own_group = True
    try:
        state = _check_out(run, resume)
        if world > 1:
            dist.barrier()  # every process has looked at the folder before rank 0 writes to it
        return _setup_and_train(cfg, run, state, resume, progress, rank, world, local_rank)
    finally:
        if own_group:
            dist.destroy_process_group()


def _check_out(run: Path, resume: bool) -> dict | None:
    """The checkpoint to resume from (or ``None``), after checking that ``run`` may be written."""
    ckpt_path = run / "checkpoint.pt"
    if run.exists() and not run.is_dir():
        raise RunError(f"--out {run} exists and is not a folder")
    has_run = (run / "config.json").exists() or ckpt_path.exists()
    if has_run and not resume:
        raise RunError(f"{run} already holds a training run; pass resume=True (--resume) to continue it, or choose another --out")
    if not has_run and run.is_dir() and any(run.iterdir()):
        raise RunError(f"--out {run} is a non-empty folder that is not a run; choose an empty or new folder")
    return load_pt(ckpt_path, "checkpoint") if resume and ckpt_path.exists() else None


def _setup_and_train(cfg: dict, run: Path, state: dict | None, resume: bool, progress: bool, rank: int, world: int,
                     local_rank: int) -> Path:
    use_cuda = torch.cuda.is_available() and cfg["device"] != "cpu"
    if cfg["device"] == "cuda" and not torch.cuda.is_available():
        raise RunError("device 'cuda' asked but no CUDA device is available")
    device = torch.device(f"cuda:{local_rank}" if use_cuda else "cpu")
    if use_cuda:
        torch.cuda.set_device(device)
    deterministic = cfg["deterministic"] == "on" or (cfg["deterministic"] == "auto" and not use_cuda)
    previous_det = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(deterministic)
    if use_cuda:
        torch.backends.cudnn.benchmark = not deterministic
    try:
        return _train(cfg, run, state, resume, progress, rank, world, device, use_cuda, deterministic)
    finally:
        torch.use_deterministic_algorithms(previous_det)


def _train(cfg: dict, run: Path, state: dict | None, resume: bool, progress: bool, rank: int, world: int,
           device: torch.device, use_cuda: bool, deterministic: bool) -> Path:
    from tqdm import tqdm

    ds = load_dataset(cfg["data"])
    if state is not None or (resume and (run / "config.json").exists()):
        meta = read_run(run)
        _check_resume(meta["config"], cfg, run)
        derived = meta["derived"]
        if state is not None and state["world_size"] != world:
            raise RunError(f"{run} was trained on {state['world_size']} processes; resume it on the same number (got {world})")
    else:
        derived = _derive(cfg, ds)
    if derived["dataset"]["image_size"] != list(ds.image_size) or derived["dataset"]["n_images"] != ds.n_images:
        raise RunError(f"dataset {cfg['data']} ({ds.n_images} images of {list(ds.image_size)}) is not the one "
                       f"{run} was started on ({derived['dataset']['n_images']} of {derived['dataset']['image_size']})")

    train_data = open_pairs(cfg, "train", dataset=ds)
    if train_data.channels != derived["in_channels"]:
        raise RunError(f"dataset {cfg['data']} with maps {cfg['maps']} gives {train_data.channels} input channels; "
                       f"the run expects {derived['in_channels']}")
    n_val = len(ds.pairs("val"))
    val_data = open_pairs(cfg, "val", indices=np.arange(min(cfg["val_pairs"] or n_val, n_val)), dataset=ds)
    per_epoch = min(cfg["train_pairs_per_epoch"] or len(train_data), len(train_data))
    global_batch = cfg["batch_size"] * world
    if per_epoch < global_batch:
        raise RunError(f"{per_epoch} training pairs per epoch are fewer than one global batch of {global_batch} "
                       f"({cfg['batch_size']} × {world} processes); lower batch_size")
    if len(val_data) < world:
        raise RunError(f"the validation split has {len(val_data)} pairs; need at least one per process ({world})")

    torch.manual_seed(cfg["seed"])
    np.random.seed(cfg["seed"])
    random.seed(cfg["seed"])
    model = model_from_derived(cfg, derived, cfg["pretrained"] if state is None else None)
    if state is None:
        if cfg["stage1_run"]:
            _transfer_stage1(model, cfg)
        in_mean, in_std = _input_statistics(train_data, cfg["norm_pairs"], cfg["input_norm"])
        lab_mean, lab_std = _label_statistics(train_data.labels, cfg["standardize_labels"])
        model.set_statistics(in_mean, in_std, lab_mean, lab_std)
        derived["input_normalization"] = {"mode": cfg["input_norm"], "mean": in_mean, "std": in_std,
                                          "n_pairs": min(cfg["norm_pairs"], len(train_data))}
        derived["label_standardization"] = {
            "enabled": cfg["standardize_labels"], "mean": lab_mean, "std": lab_std, "from": "training split, all pairs",
            "inverted_at_inference": "FusionNet.forward returns backbone(x)·label_std + label_mean (buffers in every "
                                     "state dict and export), so outputs are in m/s and rad/s"}
    channels_last = cfg["channels_last"] == "auto" and use_cuda
    model = model.to(device)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    # The fused kernel: one pass over the parameters (10× faster than the per-tensor loop on CPU).
    optimizer = torch.optim.Adam(_decay_groups(model, cfg["weight_decay"]), lr=cfg["lr"], fused=True)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, cfg["lr_drop_period"] or 1, cfg["lr_drop_factor"] or 1.0)
    amp_dtype = None
    if cfg["amp"] == "auto" and use_cuda:
        amp_dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=amp_dtype == torch.float16)

    def autocast():
        return torch.autocast("cuda", dtype=amp_dtype) if amp_dtype is not None else contextlib.nullcontext()

    start, best, best_epoch, bad, history, stop_reason = 0, math.inf, None, 0, [], None
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        scaler.load_state_dict(state["scaler"])
        start, best, best_epoch, bad = state["epoch"], state["best_val"], state["best_epoch"], state["bad_epochs"]
        history = list(state["history"])
        stop_reason = state["stop_reason"] if state["stop_reason"] == "early stopping" else None
    net: nn.Module = model
    if world > 1:
        net = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if use_cuda else None)

    run_record = {
        "format_version": FORMAT_VERSION, "kind": "fusionservo-run", "config": cfg, "preset_notes": PRESET_NOTES[cfg["preset"]],
        "derived": derived, "world_size": world, "global_batch": global_batch, "device": str(device),
        "amp": str(amp_dtype).replace("torch.", "") if amp_dtype else "off", "channels_last": channels_last,
        "deterministic": deterministic,
        "seeds": {"torch, numpy, random before building the network": cfg["seed"],
                  "torch after setup (dropout)": f"seed + rank = {cfg['seed']} + rank",
                  "training pairs of each epoch": "numpy default_rng([seed, epoch, 1])",
                  "order within an epoch": "DistributedSampler(seed=seed).set_epoch(epoch)"},
        "loss": "RMSE over the batch and the 6 channels of the standardized twist",
        "losses_in_metrics_csv": "train_loss: mean batch RMSE; val_loss: RMSE over the validation pairs; standardized units",
        "versions": {"fusionservo": __version__, "torch": torch.__version__, "python": platform.python_version()},
    }
    if rank == 0:
        run.mkdir(parents=True, exist_ok=True)
        write_json_atomic(run / "config.json", run_record)
    if state is not None:
        _set_rng_state(state["rng"][rank], use_cuda)
    else:
        torch.manual_seed(cfg["seed"] + rank)
    if state is not None and state["finished"] and (stop_reason or start >= cfg["epochs"]):
        return run

    t_train, n_seen = 0.0, 0
    for epoch in range(start, cfg["epochs"]):
        if stop_reason:
            break
        t0 = time.perf_counter()
        idx = epoch_subset(len(train_data), cfg["train_pairs_per_epoch"], cfg["seed"], epoch)
        subset = train_data if idx is None else Subset(train_data, idx)
        sampler = DistributedSampler(subset, num_replicas=world, rank=rank, shuffle=True, seed=cfg["seed"])
        sampler.set_epoch(epoch)
        loader = DataLoader(subset, batch_size=cfg["batch_size"], sampler=sampler, num_workers=cfg["workers"],
                            pin_memory=use_cuda, drop_last=True)
        net.train()
        lr = optimizer.param_groups[0]["lr"]
        losses = []
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{cfg['epochs']}", unit="batch", leave=False,
                   disable=not (progress and rank == 0))
        for x, y in bar:
            x, y = x.to(device, non_blocking=True), y.to(device, non_blocking=True)
            if channels_last:
                x = x.contiguous(memory_format=torch.channels_last)
            with autocast():
                out = net(x, standardized=True)
            err = out.float() - (y - model.label_mean) / model.label_std
            loss, value = _rmse_loss(err, world)
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(optimizer)
            scaler.update()
            losses.append(float(value))
            bar.set_postfix(rmse=f"{losses[-1]:.4f}")
        t_epoch_train = time.perf_counter() - t0
        t_train += t_epoch_train
        n_seen += len(losses) * global_batch
        scheduler.step()
        val = _validate(model, val_data, rank, world, 2 * cfg["batch_size"], device, channels_last, autocast)
        improved = val < best
        if improved:
            best, best_epoch, bad = val, epoch + 1, 0
        else:
            bad += 1
        if cfg["patience"] is not None and bad >= cfg["patience"]:
            stop_reason = "early stopping"
        history.append({"epoch": epoch + 1, "train_loss": float(np.mean(losses)), "val_loss": val, "lr": lr,
                        "time": time.perf_counter() - t0})
        finished = bool(stop_reason) or epoch + 1 == cfg["epochs"]
        rng = [None] * world
        if world > 1:
            dist.all_gather_object(rng, _rng_state(use_cuda))
        else:
            rng = [_rng_state(use_cuda)]
        if rank == 0:
            if improved:
                save_atomic({"format_version": FORMAT_VERSION, "kind": "model", "model": model.state_dict(),
                             "epoch": epoch + 1, "val_loss": val}, run / "best.pt")
            save_atomic({"format_version": FORMAT_VERSION, "kind": "checkpoint", "epoch": epoch + 1,
                         "model": model.state_dict(), "optimizer": optimizer.state_dict(),
                         "scheduler": scheduler.state_dict(), "scaler": scaler.state_dict(), "rng": rng,
                         "best_val": best, "best_epoch": best_epoch, "bad_epochs": bad, "history": history,
                         "finished": finished, "stop_reason": stop_reason or ("epochs" if finished else None),
                         "world_size": world}, run / "checkpoint.pt")
            _write_metrics(run, history)
            if progress:
                tqdm.write(f"epoch {epoch + 1}: train {history[-1]['train_loss']:.4f} val {val:.4f} "
                           f"lr {lr:.2g} {history[-1]['time']:.1f}s{' *' if improved else ''}", file=sys.stderr)
        if world > 1:
            dist.barrier()

    if rank == 0:
        write_json_atomic(run / "summary.json", {
            "run": str(run), "epochs_completed": len(history), "best_epoch": best_epoch, "best_val_loss": best,
            "stop_reason": stop_reason or "epochs", "world_size": world, "device": str(device),
            "train_seconds_this_session": round(t_train, 3),
            "train_samples_per_s_this_session": round(n_seen / t_train, 3) if t_train > 0 else None,
            "init": derived["init"]["mode"]})
    if world > 1:
        dist.barrier()
    return run


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m fusionservo.train CONFIG.json [--resume]``: the entry point for ``torchrun``."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m fusionservo.train", description="Train from a JSON config (works under torchrun).")
    ap.add_argument("config", help="JSON file with the config dict (see fusionservo.train.DEFAULTS)")
    ap.add_argument("--resume", action="store_true", help="continue the run from its last checkpoint")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    config = json.loads(Path(args.config).read_text())
    run = train({**config, "resume": args.resume, "progress": not args.quiet})
    if dist_env()[0] == 0:
        print(json.dumps(json.loads((run / "summary.json").read_text()), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
