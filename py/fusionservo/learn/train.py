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
- ``servo`` — for closed-loop servoing on 2 cores (issue 11; with three DAgger rounds,
  :mod:`fusionservo.learn.dagger`, ≤ 20 minutes in all): as ``cpu`` but with ``resnet18-quarter``
  (ResNet-18's layout at quarter width) at 96×96 and training pairs rendered afresh every epoch
  around the dataset's scene (:mod:`fusionservo.data.fresh_pairs`, ``train_source="fresh"``: zero,
  fine and wide displacements), 6,400 per epoch for 10 epochs, learning rate dropped after 8.
  ``config.json`` lists every difference from ``paper`` (``preset_notes``).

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

Several devices: launch with ``torchrun --nproc_per_node N -m fusionservo.learn.train CONFIG.json``
(or ``torchrun … -m fusionservo.cli train …``); multi-node the same way with torchrun's
rendezvous flags and a run folder on a shared file system. Each process takes one device and a
``DistributedSampler`` shard; rank 0 writes every file; batch-norm statistics stay per device. The
loss of each process is scaled so that the averaged gradient is that of the RMSE over the global
batch. On CUDA, mixed precision (bf16 where supported, else fp16 with loss scaling) and
channels-last are used; on CPU only when asked (``amp="bf16"``, ``channels_last="on"``), and
deterministic algorithms are on.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import random
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler, Subset
from torch.utils.data import Dataset as TorchDataset

from .. import __version__
from .._folders import check_out_path, clear_stale_writes, output_lock
from .._io import sha256_file, write_json_atomic
from ..data.dataset import fingerprint
from ..data.dataset import load as load_dataset
from ..data.torch_data import PairDataset
from ..maps.stack import IMAGE_CHANNELS, channel_order
from ..models import FusionNet, transfer_map_filters
from .config import DEFAULTS, FORMAT_VERSION, PRESET_NOTES, PRESETS, resolve_config
from .run_folder import RunError, load_pt, load_run, model_from_derived, read_run, save_atomic, write_metrics

__all__ = ["DEFAULTS", "PRESETS", "PRESET_NOTES", "RunError", "dist_env", "epoch_subset", "load_run", "open_pairs",
           "read_run", "resolve_config", "train"]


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
    from ..maps import load_maps

    specs = []
    for kind in kinds:
        meta = load_maps(ds, kind).meta
        specs.append({k: meta[k] for k in ("name", "kind", "params", "channels") if k in meta}
                     | ({"normalization": meta["normalization"]} if meta.get("normalization") else {}))
    return specs


def _dataset_record(ds) -> dict:
    return {"root": str(Path(ds.root).resolve()), "n_images": ds.n_images, "image_size": list(ds.image_size),
            "seed": ds.meta["seed"], "lambda": ds.lam, "split_mode": ds.meta["splits"]["mode"],
            "pairs": ds.meta["splits"]["pairs"], "fingerprint": fingerprint(ds)}


def check_same_dataset(derived: Mapping, ds, run: Path, how_to_insist: str, insist: bool = False) -> None:
    """Refuses a dataset other than the one ``run`` was started on: its size, then (runs that
    recorded one, unless ``insist``) its :func:`~fusionservo.data.dataset.fingerprint`;
    ``how_to_insist`` ends the message."""
    rec = derived["dataset"]
    if rec["image_size"] != list(ds.image_size) or rec["n_images"] != ds.n_images:
        raise RunError(f"dataset {ds.root} ({ds.n_images} images of {list(ds.image_size)}) is not the one "
                       f"{run} was started on ({rec['n_images']} of {rec['image_size']})")
    if not insist and rec.get("fingerprint") not in (None, fingerprint(ds)):
        raise RunError(f"dataset {ds.root} has changed since {run} was started on it (regenerated or modified: "
                       f"its fingerprint differs); {how_to_insist}")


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
        init.update(path=cfg["pretrained"], sha256=sha256_file(cfg["pretrained"]))
    if cfg["stage1_run"]:
        init["map_channels_from"] = cfg["stage1_run"]
    if cfg["init_run"]:
        init.update(mode="fine-tune", run=cfg["init_run"])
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


def _init_model(cfg: Mapping, derived: Mapping) -> FusionNet:
    meta, init = load_run(cfg["init_run"])
    theirs = {"arch": meta["config"]["arch"], "input_size": meta["config"]["input_size"],
              "in_channels": meta["derived"]["in_channels"], "maps": meta["config"]["maps"]}
    ours = {"arch": cfg["arch"], "input_size": cfg["input_size"], "in_channels": derived["in_channels"], "maps": cfg["maps"]}
    if theirs != ours:
        raise RunError(f"init_run {cfg['init_run']} has {theirs}; this run needs {ours} to fine-tune it")
    return init


def _decay_groups(model: nn.Module, weight_decay: float) -> list[dict]:
    # L2 on convolution and linear weights only (MATLAB: BiasL2Factor 0); biases and norms none.
    decay = [p for p in model.parameters() if p.ndim > 1]
    rest = [p for p in model.parameters() if p.ndim <= 1]
    return [{"params": decay, "weight_decay": weight_decay}, {"params": rest, "weight_decay": 0.0}]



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
        # One writer per run folder (rank 0 of one job); the kernel drops the lock if the job dies.
        with output_lock(run) if rank == 0 else contextlib.nullcontext():
            state = _check_out(run, resume, clean=rank == 0)
            if world > 1:
                dist.barrier()  # every process has looked at the folder before rank 0 writes to it
            return _setup_and_train(cfg, run, state, resume, progress, rank, world, local_rank,
                                    bool(config.get("allow_dataset_change", False)))
    finally:
        if own_group:
            dist.destroy_process_group()


def _check_out(run: Path, resume: bool, clean: bool) -> dict | None:
    """The checkpoint to resume from (or ``None``), after checking that ``run`` may be written;
    ``clean`` (the lock holder) removes what a killed write of this run left."""
    ckpt_path = run / "checkpoint.pt"
    try:
        check_out_path(run)
    except ValueError as e:
        raise RunError(str(e)) from None
    if clean and run.is_dir():
        clear_stale_writes(run)  # a run killed while it wrote its first file leaves only that file's temporary
    has_run = (run / "config.json").exists() or ckpt_path.exists()
    if has_run and not resume:
        raise RunError(f"{run} already holds a training run; pass resume=True (--resume) to continue it, or choose another --out")
    if not has_run and run.is_dir() and any(run.iterdir()):
        raise RunError(f"--out {run} is a non-empty folder that is not a run; choose an empty or new folder")
    return load_pt(ckpt_path, "checkpoint") if resume and ckpt_path.exists() else None


def _setup_and_train(cfg: dict, run: Path, state: dict | None, resume: bool, progress: bool, rank: int, world: int,
                     local_rank: int, allow_dataset_change: bool) -> Path:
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
        return _train(cfg, run, state, resume, progress, rank, world, device, use_cuda, deterministic,
                      allow_dataset_change)
    finally:
        torch.use_deterministic_algorithms(previous_det)


def _train(cfg: dict, run: Path, state: dict | None, resume: bool, progress: bool, rank: int, world: int,
           device: torch.device, use_cuda: bool, deterministic: bool, allow_dataset_change: bool) -> Path:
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
    check_same_dataset(derived, ds, run, "pass allow_dataset_change=True (--allow-dataset-change) to resume on it anyway",
                       insist=allow_dataset_change)

    train_data = open_pairs(cfg, "train", dataset=ds)
    if train_data.channels != derived["in_channels"]:
        raise RunError(f"dataset {cfg['data']} with maps {cfg['maps']} gives {train_data.channels} input channels; "
                       f"the run expects {derived['in_channels']}")
    n_val = len(ds.pairs("val"))
    val_data = open_pairs(cfg, "val", indices=np.arange(min(cfg["val_pairs"] or n_val, n_val)), dataset=ds)
    per_epoch = min(cfg["train_pairs_per_epoch"] or len(train_data), len(train_data))
    if cfg["train_source"] == "fresh":  # rendered anew: not bounded by the stored split
        per_epoch = cfg["train_pairs_per_epoch"]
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
        if cfg["init_run"]:
            # Weights and buffers (input normalization, label scale) of the run fine-tuned: its outputs keep their units.
            model.load_state_dict(_init_model(cfg, derived).state_dict())
            in_mean, in_std = model.input_mean.flatten().tolist(), model.input_std.flatten().tolist()
            lab_mean, lab_std = model.label_mean.tolist(), model.label_std.tolist()
        else:
            in_mean, in_std = _input_statistics(train_data, cfg["norm_pairs"], cfg["input_norm"])
            lab_mean, lab_std = _label_statistics(train_data.labels, cfg["standardize_labels"])
            model.set_statistics(in_mean, in_std, lab_mean, lab_std)
        derived["input_normalization"] = {"mode": cfg["input_norm"], "mean": in_mean, "std": in_std,
                                          "n_pairs": min(cfg["norm_pairs"], len(train_data))}
        derived["label_standardization"] = {
            "enabled": cfg["standardize_labels"], "mean": lab_mean, "std": lab_std, "from": "training split, all pairs",
            "inverted_at_inference": "FusionNet.forward returns backbone(x)·label_std + label_mean (buffers in every "
                                     "state dict and export), so outputs are in m/s and rad/s"}
    channels_last = cfg["channels_last"] == "on" or (cfg["channels_last"] == "auto" and use_cuda)
    model = model.to(device)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    # The fused kernel: one pass over the parameters (10× faster than the per-tensor loop on CPU).
    optimizer = torch.optim.Adam(_decay_groups(model, cfg["weight_decay"]), lr=cfg["lr"], fused=True)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, cfg["lr_drop_period"] or 1, cfg["lr_drop_factor"] or 1.0)
    amp_dtype = torch.bfloat16 if cfg["amp"] == "bf16" else None
    if cfg["amp"] == "auto" and use_cuda:
        amp_dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=amp_dtype == torch.float16)

    def autocast():
        if amp_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast("cuda" if use_cuda else "cpu", dtype=amp_dtype)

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
                  "training pairs of each epoch": ("numpy default_rng([seed, epoch, 3]): fresh poses (data.fresh_pairs)"
                                                   if cfg["train_source"] == "fresh" else "numpy default_rng([seed, epoch, 1])"),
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

    fresh = None
    if cfg["train_source"] == "fresh":
        from ..data.fresh_pairs import DEFAULT_SCALES, FreshPairs, scenes_like
        from ..data.sampler import PoseSampler

        base = PoseSampler.from_dict(ds.meta["sampler"])
        scenes = scenes_like(ds.scene(), cfg["fresh_scenes"])
        lam = ds.lam if cfg["lam"] is None else cfg["lam"]
        scales = DEFAULT_SCALES if cfg["fresh_scales"] is None else cfg["fresh_scales"]

        states = None
        if cfg["fresh_states"] is not None:
            with np.load(cfg["fresh_states"]) as f:
                states = (f["desired"], f["current"])

        def fresh(epoch: int) -> FreshPairs:
            return FreshPairs(scenes, base, per_epoch, cfg["seed"], epoch, lam, derived["map_specs"], scales,
                              states=states, input_size=cfg["input_size"])

    t_train, n_seen = 0.0, 0
    for epoch in range(start, cfg["epochs"]):
        if stop_reason:
            break
        t0 = time.perf_counter()
        if fresh is not None:
            subset = fresh(epoch)  # already in random order; read in order so each rendered chunk is used whole
        else:
            idx = epoch_subset(len(train_data), cfg["train_pairs_per_epoch"], cfg["seed"], epoch)
            subset = train_data if idx is None else Subset(train_data, idx)
        sampler = DistributedSampler(subset, num_replicas=world, rank=rank, shuffle=fresh is None, seed=cfg["seed"])
        sampler.set_epoch(epoch)
        # Fresh pairs render in Rust's thread pool, which a forked worker would inherit locked: spawn.
        context = "spawn" if fresh is not None and cfg["workers"] > 0 else None
        loader = DataLoader(subset, batch_size=cfg["batch_size"], sampler=sampler, num_workers=cfg["workers"],
                            pin_memory=use_cuda, drop_last=True, multiprocessing_context=context)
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
            if not math.isfinite(losses[-1]):
                raise RunError(f"training diverged at epoch {epoch + 1}, batch {len(losses)}: the loss is {losses[-1]} "
                               f"at learning rate {lr:.3g}; lower it (--lr) — the last finished epoch's checkpoint is kept")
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
            write_metrics(run, history)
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
    """``python -m fusionservo.learn.train CONFIG.json [--resume]``: the entry point for ``torchrun``."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m fusionservo.learn.train", description="Train from a JSON config (works under torchrun).")
    ap.add_argument("config", help="JSON file with the config dict (see fusionservo.learn.config.DEFAULTS)")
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
