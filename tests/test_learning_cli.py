"""The train / evaluate / export / ablate subcommands (``fusionservo.cli.learning``): JSON summaries,
files, and bad input as one line on stderr with exit status 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fusionservo.learn.ablate import ablate, grid_map_specs, read_grid
from fusionservo.cli import main
from fusionservo.data.dataset import load
from fusionservo.learn.export import export
from fusionservo.maps import load_maps
from fusionservo.policy import load_policy
from fusionservo.learn.config import DEFAULTS, PRESETS
from test_learning_fixtures import make_dataset

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("cli") / "ds", n=10, size=40).root


TINY = ["--preset", "cpu", "--arch", "ribeiro", "--input-size", "32", "--epochs", "1", "--batch-size", "8",
        "--pairs-per-epoch", "32", "--quiet"]


def test_train_evaluate_export_print_json_summaries(data, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--data", str(data), "--out", str(run), "--seed", "3", *TINY]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["epochs_completed"] == 1 and (run / "summary.json").is_file()
    assert json.loads((run / "config.json").read_text())["config"]["seed"] == 3
    assert main(["evaluate", "--run", str(run), "--no-plots", "--quiet"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert len(ev["mse"]) == 6 and ev["n_samples"] > 0 and (run / "eval" / "test" / "metrics.json").is_file()
    assert main(["export", "--run", str(run), "--format", "onnx"]) == 0
    ex = json.loads(capsys.readouterr().out)
    assert ex["file"].endswith("model.onnx") and ex["parity"]["max_abs_diff"] < 1e-4


@pytest.mark.parametrize("argv,message", [
    (["evaluate", "--run", "/nonexistent/run"], "run folder not found"),
    (["export", "--run", "/nonexistent/run"], "run folder not found"),
    (["train", "--data", "/nonexistent/ds", "--out", "OUT"], "is not a dataset"),
    (["train", "--data", "DATA", "--out", "OUT", "--maps", "surf"], "maps 'surf' are not computed"),
    (["train", "--data", "DATA", "--out", "OUT", "--maps", "hog"], "unknown map kind"),
    (["ablate", "--grid", "/nonexistent/grid.json", "--out", "OUT"], "ablation grid not found"),
])
def test_bad_input_is_one_line_and_status_2(data, tmp_path, capsys, argv, message):
    argv = [str(data) if a == "DATA" else str(tmp_path / "out") if a == "OUT" else a for a in argv]
    assert main(argv + (["--quiet"] if argv[0] in ("train", "evaluate") else [])) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_ablation_table_over_seeds(data, tmp_path, capsys):
    base = {"data": str(data), "preset": "cpu", "arch": "ribeiro", "input_size": 32, "batch_size": 8,
            "train_pairs_per_epoch": 16, "val_pairs": 8, "epochs": 1}
    configs = [{"name": "plain"}, {"name": "small-lr", "lr": 1e-4}]
    table = ablate(configs, [0, 1], tmp_path / "abl", base, max_pairs=6, progress=False)
    assert [r["name"] for r in table["rows"]] == ["plain", "small-lr"]
    for row in table["rows"]:
        assert len(row["seeds"]) == 2 and len(row["rel_rmse"]["mean"]) == 6 and len(row["rel_rmse"]["std"]) == 6
        per_seed = [s["mse_seed000_x1e-6"][0] for s in row["seeds"]]
        assert row["mse_seed000_x1e-6"]["mean"][0] == pytest.approx(sum(per_seed) / 2)
    assert "± " in (tmp_path / "abl" / "ablation.md").read_text()
    assert json.loads((tmp_path / "abl" / "ablation.json").read_text())["seeds"] == [0, 1]
    # Through the CLI, a finished ablation is reused and the table rewritten.
    grid = tmp_path / "grid.json"
    grid.write_text(json.dumps({"base": base, "configs": configs}))
    assert main(["ablate", "--grid", str(grid), "--seeds", "0,1", "--out", str(tmp_path / "abl"),
                    "--max-pairs", "6", "--quiet"]) == 0
    assert [r["name"] for r in json.loads(capsys.readouterr().out)["rows"]] == ["plain", "small-lr"]
    with pytest.raises(ValueError, match="distinct file-safe 'name's"):
        ablate([{"name": "a b"}], [0], tmp_path / "x", base)
    with pytest.raises(ValueError, match="'seed' is set by ablate itself"):
        ablate([{"name": "a", "seed": 3}], [0], tmp_path / "x", base)


def test_ablation_computes_grid_maps_and_chains_two_stages(data, tmp_path, capsys):
    base = {"data": str(data), "preset": "cpu", "arch": "ribeiro", "input_size": 32, "batch_size": 8,
            "train_pairs_per_epoch": 16, "val_pairs": 8, "epochs": 1}
    maps = {"moments-tahri@tiny": {"kind": "moments-tahri", "params": {"grid": [3, 4], "overlap": True}}}
    configs = [{"name": "maps-only", "maps": ["moments-tahri@tiny"], "use_images": False},
               {"name": "two-stage", "maps": ["moments-tahri@tiny"], "stage1_run": "@maps-only"}]
    grid = tmp_path / "grid.json"
    grid.write_text(json.dumps({"base": base, "configs": configs, "maps": maps}))
    out = tmp_path / "abl"
    assert main(["ablate", "--grid", str(grid), "--seeds", "4", "--out", str(out), "--max-pairs", "6", "--quiet",
                 "--set", "lr=0.0003"]) == 0
    assert [r["name"] for r in json.loads(capsys.readouterr().out)["rows"]] == ["maps-only", "two-stage"]
    stored = load_maps(data, "moments-tahri@tiny")
    assert stored.meta["params"] == {"grid": [3, 4], "overlap": True, "foreground": "dark"}
    run = json.loads((out / "two-stage" / "seed4" / "config.json").read_text())["config"]
    assert run["stage1_run"] == str(out / "maps-only" / "seed4") and run["lr"] == 0.0003
    # The exported policy computes the variant's maps, with its parameters, at inference.
    policy = load_policy(export(out / "two-stage" / "seed4", "onnx"))
    assert policy.maps == ["moments-tahri@tiny"]
    image = np.asarray(load(data).images[2])
    assert np.abs(policy.maps_of(image)["moments-tahri@tiny"].astype(int) - stored.maps[2]).max() <= 1
    with pytest.raises(ValueError, match="stage1_run '@later' must name an earlier config"):
        ablate([{"name": "a", "stage1_run": "@later"}, {"name": "later"}], [0], tmp_path / "x", base)
    with pytest.raises(ValueError, match="a map name is KIND or KIND@VARIANT of its kind"):
        ablate([{"name": "a"}], [0], tmp_path / "x", base, maps={"surf@x": {"kind": "seg"}})
    with pytest.raises(ValueError, match=r"maps\['surf'\] must be"):
        ablate([{"name": "a"}], [0], tmp_path / "x", base, maps={"surf": {"kind": "surf", "params": None}})
    with pytest.raises(ValueError, match="config 'a' has no 'data'"):
        ablate([{"name": "a"}], [0], tmp_path / "x", {k: v for k, v in base.items() if k != "data"})
    with pytest.raises(ValueError, match=r"unknown training keys \['gain'\]"):
        ablate([{"name": "a", "gain": 2}], [0], tmp_path / "x", base)
    assert main(["ablate", "--grid", str(grid), "--out", str(out), "--set", "lr"]) == 2
    assert "--set must be KEY=VALUE" in capsys.readouterr().err
    assert main(["ablate", "--grid", str(grid), "--out", str(out), "--configs", "two-stage", "--quiet"]) == 2
    assert "stage1_run '@maps-only' must name an earlier config" in capsys.readouterr().err
    assert main(["ablate", "--grid", str(grid), "--out", str(out), "--configs", "nope"]) == 2
    assert "--configs names ['nope']" in capsys.readouterr().err
    assert main(["ablate", "--grid", str(grid), "--seeds", "4", "--out", str(out), "--configs", "maps-only",
                 "--max-pairs", "6", "--quiet", "--set", "lr=0.0003"]) == 0
    assert [r["name"] for r in json.loads(capsys.readouterr().out)["rows"]] == ["maps-only"]


def test_seed001_grid_covers_the_paper_ablation():
    base, configs, maps = read_grid(ROOT / "bench" / "grids" / "seed001_ablation.json")
    specs = grid_map_specs(maps)
    assert base["arch"] == "alexnet" and base["preset"] in PRESETS
    names = [c["name"] for c in configs]
    for i, c in enumerate(configs):
        assert set(c) - {"name"} <= set(DEFAULTS), c
        assert all(m in maps for m in c["maps"]), c
        if "stage1_run" in c:
            first = configs[names.index(c["stage1_run"][1:])]
            assert names.index(first["name"]) < i and first["use_images"] is False and first["maps"] == c["maps"]
    used = {specs[m][0].kind for c in configs for m in c["maps"]}
    assert used == {"seg", "seg-binary", "seg-dilate", "seg-erode", "surf", "brisk", "moments-chaumette", "moments-tahri"}
    moments = {(tuple(s.params["grid"]), s.params["overlap"]) for s, _ in specs.values() if s.kind == "moments-tahri"}
    assert moments == {((12, 16), True), ((12, 16), False), ((24, 40), True)}  # 192 / 960 cells, with / without overlap
    assert any(not c["maps"] for c in configs) and any(len(c["maps"]) > 1 for c in configs)  # no fusion, hybrid
    tahri_192o = [c for c in configs if c["maps"] == ["moments-tahri@192o"] and c.get("use_images", True)]
    assert {"stage1_run" in c for c in tahri_192o} == {True, False}  # one- and two-stage
    assert {c.get("arch", base["arch"]) for c in configs} == {"alexnet", "ribeiro"}
    assert specs["surf@fsd15"][0].params["f_sd"] == pytest.approx(15 * 227 / 720, abs=1e-3)
