"""The learning subcommands of ``fusionservo``: ``train``, ``evaluate``, ``export``, ``ablate``.

:func:`register` adds them to the main CLI's subparsers. Each prints a JSON summary and leaves
one beside its outputs (``RUN/summary.json``, ``RUN/eval/<split>/metrics.json``, the export's
sidecar, ``OUT/ablation.json``); bad input raises ``ValueError`` / ``FileNotFoundError`` with a
one-line message, which the main CLI prints before exiting non-zero.

Several devices: ``torchrun --nproc_per_node N -m fusionservo.cli train ...`` (or
``python -m fusionservo.learn.train CONFIG.json``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _overrides(args: argparse.Namespace) -> dict:
    keys = {"arch": "arch", "seed": "seed", "pretrained": "pretrained", "epochs": "epochs", "batch_size": "batch_size",
            "lr": "lr", "input_size": "input_size", "pairs_per_epoch": "train_pairs_per_epoch",
            "stage1_run": "stage1_run", "workers": "workers", "device": "device"}
    cfg = {key: getattr(args, name) for name, key in keys.items() if getattr(args, name) is not None}
    if args.maps_only:
        cfg["use_images"] = False
    if args.fresh_scenes:
        cfg["fresh_scenes"] = [s.strip() for s in args.fresh_scenes.split(",") if s.strip()]
    return cfg


def _train(args: argparse.Namespace) -> int:
    from ..learn.train import dist_env, train

    config = {"data": args.data, "out": args.out, "preset": args.preset, "maps": args.maps, **_overrides(args),
              "resume": args.resume, "progress": not args.quiet, "allow_dataset_change": args.allow_dataset_change}
    run = train(config)
    if dist_env()[0] == 0:
        print(json.dumps(json.loads((run / "summary.json").read_text()), indent=2))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from ..learn.evaluate import evaluate

    result = evaluate(args.run, args.split, args.max_pairs, args.data, plots=not args.no_plots, progress=not args.quiet)
    keys = ("run", "split", "n_samples", "mse", "rmse", "r2", "rel_rmse", "mse_overall", "mse_paper", "figures")
    print(json.dumps({k: result[k] for k in keys} | {"written": str(Path(args.run) / "eval" / args.split)}, indent=2))
    return 0


def _export(args: argparse.Namespace) -> int:
    from ..learn.export import export, sidecar_path

    path = export(args.run, args.format, args.out)
    print(json.dumps({"file": str(path), **json.loads(sidecar_path(path).read_text())}, indent=2))
    return 0


def _dagger(args: argparse.Namespace) -> int:
    from ..learn.dagger import dagger

    run = dagger(args.run, args.out, starts=args.starts, steps=args.steps, every=args.every, epochs=args.epochs,
                 lr=args.lr, seed=args.seed, scenario=args.scenario, pairs=args.pairs, progress=not args.quiet,
                 workers=args.workers)
    print(json.dumps(json.loads((run / "summary.json").read_text()), indent=2))
    return 0


def _ablate(args: argparse.Namespace) -> int:
    from ..learn.ablate import ablate, read_grid

    base, configs, maps = read_grid(args.grid)
    if args.configs:
        wanted = [n.strip() for n in args.configs.split(",")]
        known = [c.get("name") for c in configs]
        missing = [n for n in wanted if n not in known]
        if missing:
            raise ValueError(f"--configs names {missing} that {args.grid} does not have; it has {known}")
        configs = [c for c in configs if c.get("name") in wanted]
    if args.data:
        base["data"] = args.data
    for item in args.set:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(f"--set must be KEY=VALUE, got {item!r}")
        try:
            base[key] = json.loads(value)
        except json.JSONDecodeError:
            base[key] = value
    table = ablate(configs, _seeds(args.seeds), args.out, base, args.split, args.max_pairs, progress=not args.quiet,
                   maps=maps)
    print(json.dumps({"out": args.out, "rows": [{"name": r["name"], "rel_rmse_mean": r["rel_rmse"]["mean"]}
                                                for r in table["rows"]]}, indent=2))
    return 0


def _seeds(text: str) -> list[int]:
    try:
        return [int(s) for s in text.split(",")]
    except ValueError:
        raise ValueError(f"--seeds must be comma-separated integers like 0,1,2, got {text!r}") from None


def register(subparsers: argparse._SubParsersAction) -> None:
    """Adds ``train``, ``evaluate``, ``export`` and ``ablate`` to the ``fusionservo`` subparsers."""
    from ..models import ARCHS
    from ..learn.config import PRESETS

    tr = subparsers.add_parser("train", help="train an early-fusion CNN (seed 000 Table 1 / seed 001 §4.1)")
    tr.add_argument("--data", required=True, help="dataset folder (from `fusionservo generate`)")
    tr.add_argument("--maps", default="none", help="maps to fuse, by stored name: none, surf, seg, surf,seg, moments-chaumette@VARIANT, … (default none)")
    tr.add_argument("--arch", choices=ARCHS, help="network (default: the preset's; paper: resnet18, paper-alexnet: alexnet)")
    tr.add_argument("--preset", choices=tuple(PRESETS), default="cpu",
                    help="paper: seed 000 Table 1; paper-alexnet: seed 001; cpu: ≤ 15 min on 2 cores (default)")
    tr.add_argument("--out", required=True, help="run folder")
    tr.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    tr.add_argument("--allow-dataset-change", action="store_true",
                    help="with --resume: continue although the dataset changed since the run started")
    tr.add_argument("--seed", type=int, help="seed of every random draw (default 0)")
    tr.add_argument("--pretrained", help="local torchvision-format state dict of the RGB network (never downloaded)")
    tr.add_argument("--epochs", type=int, help="override the preset's number of epochs")
    tr.add_argument("--batch-size", type=int, help="override the preset's mini-batch per device")
    tr.add_argument("--lr", type=float, help="override the preset's initial learning rate")
    tr.add_argument("--input-size", type=int, help="override the side the network resizes its input to")
    tr.add_argument("--pairs-per-epoch", type=int, help="override the training pairs drawn per epoch")
    tr.add_argument("--fresh-scenes", help="comma-separated photographs (builtin:NAME or files) the servo preset's fresh "
                    "pairs are rendered from, e.g. builtin:astronaut,builtin:chelsea (default: the dataset's scene)")
    tr.add_argument("--maps-only", action="store_true", help="train on the maps alone (seed 001 Fig. 5, first stage)")
    tr.add_argument("--stage1-run", help="maps-only run whose first layer initializes the map channels (Fig. 5)")
    tr.add_argument("--workers", type=int, help="data-loader worker processes")
    tr.add_argument("--device", choices=["auto", "cpu", "cuda"], help="device (default auto)")
    tr.add_argument("--quiet", action="store_true", help="no progress bars")
    tr.set_defaults(func=_train)

    ev = subparsers.add_parser("evaluate", help="per-channel MSE tables, metrics and plots of a trained run")
    ev.add_argument("--run", required=True, help="run folder")
    ev.add_argument("--split", choices=["train", "val", "test"], default="test", help="split (default test)")
    ev.add_argument("--max-pairs", type=int, help="evaluate the first N pairs (default: the run's eval_pairs)")
    ev.add_argument("--data", help="another dataset folder with the same image size and maps")
    ev.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    ev.add_argument("--quiet", action="store_true", help="no progress bar")
    ev.set_defaults(func=_evaluate)

    ex = subparsers.add_parser("export", help="export a run's best model to ONNX or TorchScript, with parity check")
    ex.add_argument("--run", required=True, help="run folder")
    ex.add_argument("--format", choices=["onnx", "torchscript"], default="onnx", help="format (default onnx)")
    ex.add_argument("--out", help="output file (default RUN/export/model.onnx or model.pt)")
    ex.set_defaults(func=_export)

    dg = subparsers.add_parser("dagger", help="one DAgger round: roll a servo policy out, fine-tune it on the states it visits")
    dg.add_argument("--run", required=True, help="run folder of a servo-preset policy (fresh pairs)")
    dg.add_argument("--out", required=True, help="run folder of the fine-tuned policy")
    dg.add_argument("--starts", type=int, default=60, help="closed-loop rollouts (default 60, start seed 2000)")
    dg.add_argument("--steps", type=int, default=500, help="steps per rollout (default 500)")
    dg.add_argument("--every", type=int, default=10, help="keep every N-th visited pose (default 10)")
    dg.add_argument("--scenario", choices=("sampled", "wide", "large"), default="sampled",
                    help="start-pose spread of the rollouts (default sampled)")
    dg.add_argument("--epochs", type=int, default=3, help="fine-tuning epochs (default 3)")
    dg.add_argument("--lr", type=float, default=1e-4, help="constant fine-tuning learning rate (default 1e-4)")
    dg.add_argument("--pairs", type=int, help="fresh pairs per fine-tuning epoch, besides the states (default: the run's)")
    dg.add_argument("--seed", type=int, default=1, help="seed of the fresh pairs mixed in (default 1)")
    dg.add_argument("--workers", type=int, help="rollout processes (default: one per core)")
    dg.add_argument("--quiet", action="store_true", help="no progress bars")
    dg.set_defaults(func=_dagger)

    ab = subparsers.add_parser("ablate", help="train and evaluate a grid of configs over seeds; mean ± std table")
    ab.add_argument("--grid", required=True, help='JSON {"base": {...}, "configs": [{"name": ..., ...}, ...]}')
    ab.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (default 0,1,2)")
    ab.add_argument("--out", required=True, help="ablation folder")
    ab.add_argument("--data", help="dataset folder (overrides the grid's base)")
    ab.add_argument("--configs", help="comma-separated config names: run only these, in the grid's order")
    ab.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a key of the grid's base (VALUE read as JSON, else as a string), e.g. --set arch=resnet18")
    ab.add_argument("--split", choices=["val", "test"], default="test", help="evaluation split (default test)")
    ab.add_argument("--max-pairs", type=int, help="evaluate the first N pairs of the split")
    ab.add_argument("--quiet", action="store_true", help="no progress bars")
    ab.set_defaults(func=_ablate)
