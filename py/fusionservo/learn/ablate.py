"""Ablations: several training configurations over several seeds, one mean ± std table.

``ablate(configs, seeds, out)`` trains and evaluates ``{**base, **config, "seed": s}`` for every
named config and seed into ``OUT/<name>/seed<s>``, then writes ``OUT/ablation.json`` and
``OUT/ablation.md``: per config and channel, the mean ± sample std (ddof = 1) over seeds of the
test MSE (seed 000 Table 2 units, ×10⁻⁶ with rad/s) and of RMSE / label std. A run already
finished is reused (train resumes it, evaluation is redone), so an interrupted ablation restarts
where it stopped.

A grid file for the CLI is JSON: ``{"base": {...}, "configs": [{"name": "surf", "maps": ["surf"]}, …]}``;
the keys are those of :data:`fusionservo.train.DEFAULTS`. An optional ``"maps": {NAME: {"kind":
KIND, "params": {...}}}`` section lists the maps the configs fuse; ablate computes the missing
ones that the configs use on every dataset they use before training (``NAME`` is ``KIND`` or
``KIND@VARIANT``, see :mod:`fusionservo.maps.store`). A two-stage config (seed 001 Fig. 5)
names its first stage as ``"stage1_run": "@NAME"``: the same seed's run of the earlier config
``NAME`` (a maps-only one).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .._folders import check_replaceable, mark, output_lock
from .._io import SAFE_NAME, json_safe, read_json, write_json_atomic, write_text_atomic
from ..geometry import TWIST_CHANNELS
from ..maps import MapSpec, compute_maps
from ..maps.store import kind_of
from .config import DEFAULTS
from .evaluate import evaluate
from .train import train

#: metrics.json entries aggregated over seeds, with how the table prints them.
METRICS = {"mse_seed000_x1e-6": ("mse_paper", "seed000_x1e-6_rad"), "rel_rmse": ("rel_rmse", None)}


def _metric(result: Mapping, key: str) -> list[float]:
    outer, inner = METRICS[key]
    values = result[outer] if inner is None else result[outer][inner]
    return [np.nan if v is None else float(v) for v in values]


def read_grid(path: str | os.PathLike) -> tuple[dict, list[dict], dict]:
    """``(base, configs, maps)`` of an ablation grid JSON file."""
    path = Path(path)
    grid = read_json(path, f"ablation grid not found: {path}")
    if not isinstance(grid, dict) or not isinstance(grid.get("configs"), list) or not isinstance(grid.get("maps", {}), dict):
        raise ValueError(f"{path} must hold {{\"base\": {{...}}, \"configs\": [{{\"name\": ..., ...}}, ...], "
                         f"\"maps\" (optional): {{NAME: {{\"kind\": ..., \"params\": {{...}}}}}}}}")
    return dict(grid.get("base", {})), list(grid["configs"]), dict(grid.get("maps", {}))


def grid_map_specs(maps: Mapping[str, Mapping]) -> dict[str, tuple[MapSpec, str | None]]:
    """``{name: (spec, variant)}`` of a grid's ``maps`` section, checked: each name is its kind
    or ``kind@variant``."""
    out = {}
    for name, entry in maps.items():
        if (not isinstance(entry, Mapping) or set(entry) - {"kind", "params"} or "kind" not in entry
                or not isinstance(entry.get("params", {}), Mapping)):
            raise ValueError(f"maps[{name!r}] must be {{\"kind\": KIND, \"params\": {{...}}}}, got {entry!r}")
        if kind_of(name) != entry["kind"]:
            raise ValueError(f"maps[{name!r}] has kind {entry['kind']!r}; a map name is KIND or KIND@VARIANT of its kind")
        params = {k: tuple(v) if isinstance(v, list) else v for k, v in entry.get("params", {}).items()}
        out[name] = (MapSpec(entry["kind"], params), name.partition("@")[2] if "@" in name else None)
    return out


def _stage1_ref(settings: Mapping) -> str | None:
    """The config name in a ``"stage1_run": "@NAME"`` setting, else ``None``."""
    ref = settings.get("stage1_run")
    return ref[1:] if isinstance(ref, str) and ref.startswith("@") else None


def ablate(configs: Sequence[Mapping], seeds: Sequence[int], out: str | os.PathLike, base: Mapping | None = None,
           split: str = "test", max_pairs: int | None = None, progress: bool = True,
           maps: Mapping[str, Mapping] | None = None) -> dict:
    """Trains and evaluates each config for each seed; returns (and writes) the mean ± std table.

    ``maps`` (a grid's ``maps`` section) are computed first where missing."""
    base = dict(base or {})
    specs = grid_map_specs(maps or {})
    names = [c.get("name") for c in configs]
    if not configs or any(not isinstance(n, str) or not SAFE_NAME.match(n) for n in names) or len(set(names)) != len(names):
        raise ValueError(f"configs must be a non-empty list of dicts with distinct file-safe 'name's, got names {names}")
    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be a non-empty list of distinct integers, got {seeds}")
    for key in ("seed", "out"):
        if key in base or any(key in c for c in configs):
            raise ValueError(f"{key!r} is set by ablate itself; remove it from the base and the configs")
    unknown = sorted({k for c in (base, *configs) for k in c} - set(DEFAULTS) - {"name"})
    if unknown:
        raise ValueError(f"unknown training keys {unknown} in the grid's base or configs; expected keys of fusionservo.train.DEFAULTS")
    for i, cfg in enumerate(configs):
        merged = {**base, **cfg}
        ref = _stage1_ref(merged)
        if ref is not None and ref not in names[:i]:
            raise ValueError(f"config {cfg['name']!r}: stage1_run '@{ref}' must name an earlier config, one of {names[:i]}")
        if merged.get("data") is None:
            raise ValueError(f"config {cfg['name']!r} has no 'data': set it in the grid's base or pass --data")
    out = Path(out)
    with output_lock(out):
        check_replaceable(out, "ablation", overwrite=False)
        mark(out, "ablation")  # an interrupted ablation is still this command's folder: the rerun resumes it
        used = {m for c in configs for m in {**base, **c}.get("maps", [])}
        for data in dict.fromkeys(str({**base, **c}["data"]) for c in configs):
            for name, (spec, variant) in specs.items():
                if name in used:
                    compute_maps(data, spec, progress=progress, variant=variant)
        rows = []
        for cfg in configs:
            settings = {k: v for k, v in cfg.items() if k != "name"}
            per_seed = []
            ref = _stage1_ref({**base, **settings})
            for seed in seeds:
                stage1 = {"stage1_run": out / ref / f"seed{seed}"} if ref is not None else {}
                run = train({**base, **settings, **stage1, "seed": seed, "out": out / cfg["name"] / f"seed{seed}",
                             "resume": True, "progress": progress})
                result = evaluate(run, split, max_pairs, progress=progress)
                per_seed.append({"seed": seed, "run": str(run), "n_samples": result["n_samples"],
                                 **{k: _metric(result, k) for k in METRICS}})
            row = {"name": cfg["name"], "settings": settings, "seeds": per_seed}
            for key in METRICS:
                a = np.array([s[key] for s in per_seed])
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # a channel without values stays NaN → null
                    row[key] = {"mean": np.nanmean(a, axis=0).tolist(),
                                "std": (np.nanstd(a, axis=0, ddof=1) if len(a) > 1 else np.zeros(6)).tolist()}
            rows.append(row)
        table = json_safe({"split": split, "seeds": seeds, "base": base, "channels": list(TWIST_CHANNELS), "rows": rows,
                           "std": "sample standard deviation over seeds (ddof = 1)"})
        write_json_atomic(out / "ablation.json", table)
        write_text_atomic(out / "ablation.md", markdown(table))
    return table


def markdown(table: Mapping) -> str:
    """The two mean ± std tables of an ablation result, in markdown."""
    head = "| config | " + " | ".join(("v_x", "v_y", "v_z", "ω_x", "ω_y", "ω_z")) + " |\n" + "|---" * 7 + "|"
    parts = [f"# Ablation over seeds {table['seeds']} ({table['split']} split)", ""]
    for key, title in (("mse_seed000_x1e-6", "MSE ×10⁻⁶ (m/s, rad/s; seed 000 Table 2 units)"),
                       ("rel_rmse", "RMSE / label std")):
        parts += [f"{title}, mean ± std:", "", head]
        for row in table["rows"]:
            cells = ["—" if m is None else f"{m:.4g} ± {s:.2g}" for m, s in zip(row[key]["mean"], row[key]["std"])]
            parts.append(f"| {row['name']} | " + " | ".join(cells) + " |")
        parts.append("")
    return "\n".join(parts)
