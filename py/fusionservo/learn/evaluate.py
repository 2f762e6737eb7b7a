"""Offline evaluation of a trained run: the papers' per-channel MSE tables, more metrics, plots.

``evaluate(run, split="test")`` predicts the twists of the split's pairs (or its first
``max_pairs``; the run's ``eval_pairs`` by default) and writes ``RUN/eval/<split>/``:

- ``metrics.json`` — ``mse``, ``rmse``, ``r2``, ``rel_rmse`` (6 numbers each, order
  vx vy vz ωx ωy ωz, SI units: m/s and rad/s), ``n_samples``, the overall MSE of seed 000 eq. (6),
  the MSE as seed 000 Table 2 prints it (×10⁻⁶, rad/s for ω) and as seed 001's tables print it
  (×10⁻⁵, °/s for ω), the same numbers for the PBVS law at λ = 0.72 (seed 001 eq. 15), and the
  lag-1 autocorrelation of the residuals;
- ``table.md`` — those tables in markdown;
- ``velocities.png`` — predicted and target twists over consecutive pairs of the split, with
  PBVS at λ = 0.72 on the same axes (seed 001 Figs. 7–8);
- ``autocorrelation.png`` — autocorrelation of the residuals per channel (seed 001 Figs. 9–10).

``rel_rmse`` is the RMSE divided by the standard deviation of the split's targets, per channel;
``r2`` is ``1 − SS_res/SS_tot`` about the split's target mean. The pairs of a split file are in
random order, so "consecutive" pairs are unrelated poses and the residuals' autocorrelation
tests independence, as seed 001 §4.3.2 reads it, not temporal smoothness.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from .. import geometry as g
from ..data.dataset import load as load_dataset
from .._io import json_safe, write_json_atomic, write_text_atomic
from ..geometry import TWIST_CHANNELS
from .run_folder import RunError, load_run
from .train import check_same_dataset, open_pairs

#: seed 001's gain for its PBVS comparison (§4.3.1).
PBVS_LAMBDA = 0.72
#: Consecutive pairs shown in the velocity plot.
PLOT_PAIRS = 50
#: Largest lag of the residual autocorrelation.
MAX_LAG = 20
_DEG = 180.0 / math.pi
_LABELS = ("v_x", "v_y", "v_z", "ω_x", "ω_y", "ω_z")


def channel_metrics(pred: np.ndarray, target: np.ndarray) -> dict:
    """Per-channel ``mse``, ``rmse``, ``r2`` and ``rel_rmse`` (lists of 6) of ``(N, 6)`` arrays."""
    pred, target = np.asarray(pred, np.float64), np.asarray(target, np.float64)
    err = pred - target
    mse = (err**2).mean(axis=0)
    var = target.var(axis=0)
    std = np.sqrt(var)
    with np.errstate(divide="ignore", invalid="ignore"):
        r2 = np.where(var > 0, 1.0 - mse / var, np.nan)
        rel = np.where(std > 0, np.sqrt(mse) / std, np.nan)
    return {"mse": mse.tolist(), "rmse": np.sqrt(mse).tolist(), "r2": r2.tolist(), "rel_rmse": rel.tolist()}


def paper_units(mse: np.ndarray) -> dict:
    """The MSE as the papers print it: seed 000 Table 2 (×10⁻⁶, rad/s) and seed 001 (×10⁻⁵, °/s)."""
    mse = np.asarray(mse, np.float64)
    deg = mse * np.array([1, 1, 1, _DEG**2, _DEG**2, _DEG**2])
    return {"seed000_x1e-6_rad": (mse / 1e-6).tolist(), "seed001_x1e-5_deg": (deg / 1e-5).tolist()}


def autocorrelation(x: np.ndarray, max_lag: int) -> np.ndarray:
    """Normalized autocorrelation ``r_k`` (``r_0 = 1``) of each column of ``x`` for lags ``0..max_lag``."""
    x = np.asarray(x, np.float64)
    x = x - x.mean(axis=0)
    denom = (x**2).sum(axis=0)
    lags = min(max_lag, len(x) - 1)
    r = np.stack([(x[: len(x) - k] * x[k:]).sum(axis=0) for k in range(lags + 1)])
    return np.where(denom > 0, r / np.where(denom > 0, denom, 1.0), 0.0)


@torch.no_grad()
def predict(model: torch.nn.Module, data, batch_size: int = 256, progress: bool = True,
            device: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """``(predictions, targets)`` ``(N, 6)`` float64 of a network over a dataset of ``(input, label)``.

    ``device``: ``"auto"`` (CUDA when available, else CPU), ``"cpu"`` or ``"cuda"``; float32 throughout.
    """
    from tqdm import tqdm

    dev = torch.device("cuda" if device == "cuda" or (device == "auto" and torch.cuda.is_available()) else "cpu")
    model = model.to(dev).eval()
    preds, targets = [], []
    for x, y in tqdm(DataLoader(data, batch_size=batch_size, shuffle=False, pin_memory=dev.type == "cuda"),
                     desc="evaluating", unit="batch", disable=not progress, leave=False):
        preds.append(model(x.to(dev, non_blocking=True)).double().cpu().numpy())
        targets.append(y.double().numpy())
    return np.concatenate(preds), np.concatenate(targets)


def _table(rows: list[tuple[str, list[float]]], header: list[str], digits: int = 4) -> str:
    lines = ["| model | " + " | ".join(header) + " |", "|---" * (len(header) + 1) + "|"]
    for name, values in rows:
        lines.append(f"| {name} | " + " | ".join("—" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"
                                                 for v in values) + " |")
    return "\n".join(lines)


def _markdown(run: Path, split: str, result: dict) -> str:
    m, p = result, result["pbvs"]
    seed000 = [f"{c} [{'m' if i < 3 else 'rad'}/s ×10⁻⁶]" for i, c in enumerate(_LABELS)]
    seed001 = [f"{c} [{'m/s' if i < 3 else '°/s'}] ×10⁻⁵" for i, c in enumerate(_LABELS)]
    return "\n".join([
        f"# Offline evaluation of `{run}`",
        "",
        f"Split `{split}` ({result['split_mode']} split), {result['n_samples']} pairs; "
        f"labels: project label law, λ = {result['label_lambda']}; PBVS: seed 001 eq. 15, λ = {PBVS_LAMBDA}.",
        "",
        "MSE as seed 000 Table 2 prints it:",
        "",
        _table([("network", m["mse_paper"]["seed000_x1e-6_rad"]), (f"PBVS λ={PBVS_LAMBDA}", p["mse_paper"]["seed000_x1e-6_rad"])], seed000),
        "",
        "MSE as seed 001's tables print it:",
        "",
        _table([("network", m["mse_paper"]["seed001_x1e-5_deg"]), (f"PBVS λ={PBVS_LAMBDA}", p["mse_paper"]["seed001_x1e-5_deg"])], seed001),
        "",
        "Other metrics of the network (SI units):",
        "",
        _table([("RMSE", m["rmse"]), ("R²", m["r2"]), ("RMSE / label std", m["rel_rmse"]),
                ("PBVS RMSE / label std", p["rel_rmse"])], list(_LABELS), digits=6),
        "",
        f"Overall MSE (seed 000 eq. 6): network {m['mse_overall']:.6g}, PBVS {p['mse_overall']:.6g}.",
        "",
    ])


def _plots(out: Path, pred: np.ndarray, target: np.ndarray, pbvs: np.ndarray, acf: np.ndarray, n: int) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = min(PLOT_PAIRS, len(pred))
    t = np.arange(k)
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    for c, ax in enumerate(axes.ravel()):
        ax.plot(t, target[:k, c], "k-", lw=1.6, label="target (label law)")
        ax.plot(t, pred[:k, c], "C0.-", lw=1.0, ms=3, label="network")
        ax.plot(t, pbvs[:k, c], "C3--", lw=1.0, label=f"PBVS λ={PBVS_LAMBDA}")
        ax.set_title(_LABELS[c])
        ax.set_ylabel("m/s" if c < 3 else "rad/s")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("consecutive pair of the split")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Linear (top) and angular (bottom) velocities (cf. seed 001 Figs. 7–8)")
    fig.tight_layout()
    fig.savefig(out / "velocities.png", dpi=110)
    plt.close(fig)

    lags = np.arange(-(len(acf) - 1), len(acf))
    bound = 1.96 / math.sqrt(n)
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True, sharey=True)
    for c, ax in enumerate(axes.ravel()):
        r = np.concatenate([acf[:0:-1, c], acf[:, c]])
        ax.stem(lags, r, basefmt=" ")
        ax.axhspan(-bound, bound, color="C1", alpha=0.2, label="95% white-noise band")
        ax.set_title(f"residual {_LABELS[c]}")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("lag")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Autocorrelation of residuals (cf. seed 001 Figs. 9–10)")
    fig.tight_layout()
    fig.savefig(out / "autocorrelation.png", dpi=110)
    plt.close(fig)
    return ["velocities.png", "autocorrelation.png"]


def evaluate(run: str | os.PathLike, split: str = "test", max_pairs: int | None = None,
             data: str | os.PathLike | None = None, batch_size: int = 256, plots: bool = True,
             progress: bool = True, device: str = "auto") -> dict:
    """Evaluates the best model of ``run`` on ``split``; writes ``RUN/eval/<split>/`` and returns metrics.json's dict.

    ``max_pairs``: evaluate the first pairs of the split only (default: the run's ``eval_pairs``,
    ``None`` = all). ``data``: another dataset folder with the same image size and maps.
    ``device``: where the network runs (:func:`predict`).
    """
    run = Path(run)
    meta, model = load_run(run)
    cfg, derived = meta["config"], meta["derived"]
    ds = load_dataset(data or cfg["data"])
    if data is None:
        check_same_dataset(derived, ds, run, f"pass data={str(ds.root)!r} (--data) to evaluate on it anyway")
    elif list(ds.image_size) != derived["dataset"]["image_size"]:
        raise RunError(f"dataset {ds.root} has {list(ds.image_size)} images; {run} was trained on "
                       f"{derived['dataset']['image_size']}")
    limit = cfg["eval_pairs"] if max_pairs is None else max_pairs
    if limit is not None and (int(limit) != limit or limit < 2):
        raise ValueError(f"max_pairs must be an integer ≥ 2, got {limit}")
    n_split = len(ds.pairs(split))
    n = n_split if limit is None else min(int(limit), n_split)
    if n < 2:
        raise ValueError(f"split {split!r} of {ds.root} has {n_split} pairs; need at least 2")
    pairs_data = open_pairs(cfg, split, indices=np.arange(n), dataset=ds)
    if pairs_data.channels != derived["in_channels"]:
        raise RunError(f"dataset {ds.root} with maps {cfg['maps']} gives {pairs_data.channels} input channels; "
                       f"{run} expects {derived['in_channels']}")
    pred, target = predict(model, pairs_data, batch_size, progress, device)
    pairs = np.asarray(ds.pairs(split))[:n]
    pbvs = g.pbvs_velocity(ds.poses[pairs[:, 1]], ds.poses[pairs[:, 0]], PBVS_LAMBDA)
    acf = autocorrelation(pred - target, MAX_LAG)

    result = {
        "run": str(run), "split": split, "split_mode": ds.meta["splits"]["mode"], "n_samples": int(n),
        "n_split": int(n_split), "channels": list(TWIST_CHANNELS), "units": "m/s for v, rad/s for ω",
        "label_lambda": cfg["lam"] if cfg["lam"] is not None else ds.lam,
        **channel_metrics(pred, target),
    }
    result["mse_overall"] = float(np.mean(result["mse"]))
    result["mse_paper"] = paper_units(result["mse"])
    result["residual_autocorrelation_lag1"] = acf[1].tolist() if len(acf) > 1 else [math.nan] * 6
    pb = channel_metrics(pbvs, target)
    result["pbvs"] = {"lambda": PBVS_LAMBDA, **pb, "mse_overall": float(np.mean(pb["mse"])), "mse_paper": paper_units(pb["mse"])}
    out = run / "eval" / split
    out.mkdir(parents=True, exist_ok=True)
    result["figures"] = _plots(out, pred, target, pbvs, acf, n) if plots else []
    result = json_safe(result)
    write_json_atomic(out / "metrics.json", result)
    write_text_atomic(out / "table.md", _markdown(run, split, result))
    return result
