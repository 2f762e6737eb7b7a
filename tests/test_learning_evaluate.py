"""Offline evaluation: the papers' MSE tables (seed 000 eq. 6 / Table 2, seed 001 tables), R², RMSE/std,
PBVS at λ = 0.72, residual autocorrelation and plots, checked against independent numpy formulas."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from fusionservo import geometry as g
from fusionservo.data.dataset import DatasetError, load
from fusionservo.learn.evaluate import autocorrelation, evaluate
from fusionservo.maps import MapSpec, compute_maps
from fusionservo.data.torch_data import PairDataset
from fusionservo.learn.run_folder import RunError, load_run
from fusionservo.learn.train import train
from test_learning_fixtures import make_dataset


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("evaluate")
    ds = make_dataset(root / "ds", n=10, size=40)
    compute_maps(ds, MapSpec("seg"), progress=False)
    return train({"data": ds.root, "out": root / "run", "preset": "cpu", "arch": "ribeiro", "input_size": 32,
                  "maps": ["seg"], "batch_size": 8, "train_pairs_per_epoch": 32, "val_pairs": 8, "epochs": 1,
                  "progress": False})


def test_metrics_match_independent_formulas(run):
    result = evaluate(run, progress=False)
    meta, model = load_run(run)
    ds = load(meta["config"]["data"])
    n = len(ds.pairs("test"))  # eval_pairs 2000 of the cpu preset > the split: all of it
    assert result["n_samples"] == n
    data = PairDataset(ds, "test", maps=["seg"])
    x = torch.stack([data[i][0] for i in range(n)])
    with torch.no_grad():
        pred = model(x).double().numpy()
    target = data.labels.astype(np.float64)
    mse = ((pred - target) ** 2).mean(axis=0)
    np.testing.assert_allclose(result["mse"], mse, rtol=1e-5)
    np.testing.assert_allclose(result["rmse"], np.sqrt(mse), rtol=1e-5)
    np.testing.assert_allclose(result["r2"], 1 - ((pred - target) ** 2).sum(0) / ((target - target.mean(0)) ** 2).sum(0), rtol=1e-5)
    np.testing.assert_allclose(result["rel_rmse"], np.sqrt(mse) / target.std(axis=0), rtol=1e-5)
    assert result["mse_overall"] == pytest.approx(((pred - target) ** 2).mean(), rel=1e-5)  # seed 000 eq. 6
    np.testing.assert_allclose(result["mse_paper"]["seed000_x1e-6_rad"], mse * 1e6, rtol=1e-5)
    deg2 = (180 / math.pi) ** 2
    np.testing.assert_allclose(result["mse_paper"]["seed001_x1e-5_deg"], mse * np.array([1, 1, 1, deg2, deg2, deg2]) * 1e5, rtol=1e-5)
    pairs = ds.pairs("test")
    pbvs = g.pbvs_velocity(ds.poses[pairs[:, 1]], ds.poses[pairs[:, 0]], 0.72)
    np.testing.assert_allclose(result["pbvs"]["mse"], ((pbvs - target) ** 2).mean(axis=0), rtol=1e-5)
    # Files: metrics.json as returned, the markdown tables and two PNG plots.
    out = run / "eval" / "test"
    on_disk = json.loads((out / "metrics.json").read_text())
    assert set(on_disk) >= {"mse", "rmse", "r2", "rel_rmse", "n_samples"} and on_disk["mse"] == result["mse"]
    table = (out / "table.md").read_text()
    assert "×10⁻⁶" in table and "°/s] ×10⁻⁵" in table and "PBVS λ=0.72" in table
    for name in ("velocities.png", "autocorrelation.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_max_pairs_and_validation_split(run):
    result = evaluate(run, "val", max_pairs=5, plots=False, progress=False)
    assert result["n_samples"] == 5 and result["split"] == "val" and result["figures"] == []
    assert (run / "eval" / "val" / "metrics.json").is_file()


def test_autocorrelation_matches_numpy_correlate():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((40, 6)).cumsum(axis=0)
    r = autocorrelation(x, 5)
    for c in range(6):
        d = x[:, c] - x[:, c].mean()
        full = np.correlate(d, d, mode="full")[len(d) - 1:]
        np.testing.assert_allclose(r[:, c], full[:6] / full[0], rtol=1e-12)


def test_evaluate_bad_input(run, tmp_path):
    with pytest.raises(FileNotFoundError, match="run folder not found"):
        evaluate(tmp_path / "missing")
    with pytest.raises(ValueError, match="max_pairs must be an integer ≥ 2"):
        evaluate(run, max_pairs=1, progress=False)
    other = make_dataset(tmp_path / "other", n=6, size=32)
    with pytest.raises(RunError, match=r"has \[32, 32\] images"):
        evaluate(run, data=other.root, progress=False)
    # Same image size, but the seg maps the run was trained with are missing.
    same = make_dataset(tmp_path / "same", n=6, size=40)
    with pytest.raises(DatasetError, match="maps 'seg' are not computed"):
        evaluate(run, data=same.root, progress=False)
