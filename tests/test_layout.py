"""The package layout: old import paths still work (deprecated), light paths stay torch-free."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=120)


def test_onnx_policy_runs_without_torch(tmp_path):
    """Train and export a tiny SURF-fusion policy here, load and call it in a fresh process: no torch there."""
    from fusionservo.learn.export import export
    from fusionservo.learn.train import train
    from fusionservo.maps import MapSpec, compute_maps
    from test_learning_fixtures import make_dataset

    ds = make_dataset(tmp_path / "ds", n=8, size=32)
    compute_maps(ds, MapSpec("surf"), progress=False)
    run = train({"data": ds.root, "out": tmp_path / "run", "preset": "cpu", "arch": "ribeiro", "input_size": 32,
                 "batch_size": 8, "epochs": 1, "train_pairs_per_epoch": 8, "val_pairs": 8, "maps": ["surf"],
                 "progress": False})
    path = export(run, "onnx")
    r = _run(f"""
        import sys
        import numpy as np
        from fusionservo.policy import load_policy
        from fusionservo.loop.servo import PolicyController
        p = load_policy({str(path)!r})
        h, w = p.image_size
        a, b = np.zeros((h, w, 3), np.uint8), np.full((h, w, 3), 90, np.uint8)
        twist = PolicyController(p)(a, b)
        assert np.shape(twist) == (6,) and np.isfinite(twist).all(), twist
        anti = PolicyController(p, antisymmetric=True)
        np.testing.assert_array_equal(anti(b, b), np.zeros(6))  # no command for two identical views
        np.testing.assert_allclose(anti(a, b), -anti(b, a), atol=1e-7)
        plain = PolicyController(p)
        np.testing.assert_allclose(anti(a, b), (plain(a, b) - plain(b, a)) / 2, atol=1e-6)
        heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'torchvision'))
        print('HEAVY', heavy)
    """)
    assert r.returncode == 0, r.stderr
    assert "HEAVY []" in r.stdout, r.stdout


def test_cli_parser_imports_no_heavy_library():
    r = _run("""
        import sys
        from fusionservo.cli import build_parser
        build_parser()
        print(sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'torchvision', 'cv2', 'scipy', 'skimage', 'matplotlib'}))
    """)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", r.stdout


@pytest.mark.parametrize("old, new", [("train", "learn.train"), ("scene", "data.scene"), ("servo", "loop.servo"),
                                      ("cli_learning", "cli.learning")])
def test_old_module_paths_warn_and_forward(old, new):
    r = _run(f"""
        import importlib, warnings
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            old = importlib.import_module("fusionservo.{old}")
        new = importlib.import_module("fusionservo.{new}")
        assert any(issubclass(x.category, DeprecationWarning) and "fusionservo.{new}" in str(x.message) for x in w), w
        name = next(n for n in dir(new) if not n.startswith("_") and callable(getattr(new, n)))
        assert getattr(old, name) is getattr(new, name)
        assert new.__name__ == "fusionservo.{new}" and new.__spec__.name == "fusionservo.{new}"
        print("OK")
    """)
    assert r.returncode == 0 and "OK" in r.stdout, r.stderr


def test_fused_input_has_one_builder():
    """Training (PairDataset) and serving (Policy) both assemble [I1, I2, A1…, A2…] with maps.stack."""
    import inspect

    from fusionservo import policy
    from fusionservo.data import fresh_pairs, torch_data
    from fusionservo.maps.stack import stack_input

    for module in (policy, torch_data, fresh_pairs):
        src = inspect.getsource(module)
        # Building channels means turning H×W×3 images channel-first: only maps.stack does that.
        assert "stack_input(" in src and "transpose(2, 0, 1)" not in src, module.__name__
    import numpy as np

    d, c = np.full((2, 3, 3), 1, np.uint8), np.full((2, 3, 3), 2, np.uint8)
    x = stack_input(d, c, [np.full((1, 2, 3), 3, np.uint8)], [np.full((1, 2, 3), 4, np.uint8)])
    assert x.shape == (8, 2, 3)
    assert [int(x[k, 0, 0]) for k in range(8)] == [1, 1, 1, 2, 2, 2, 3, 4]
    # A batch stacks as its items do.
    rng = np.random.default_rng(0)
    ds, cs, am, bm = (rng.integers(0, 256, shape, np.uint8) for shape in ((4, 2, 3, 3), (4, 2, 3, 3), (4, 2, 2, 3),
                                                                           (4, 2, 2, 3)))
    batch = stack_input(ds, cs, [am], [bm])
    assert batch.shape == (4, 10, 2, 3)
    for i in range(4):
        np.testing.assert_array_equal(batch[i], stack_input(ds[i], cs[i], [am[i]], [bm[i]]))
