"""Issue 12, fault injection: every long command is killed (SIGKILL, SIGTERM) at random points,
then rerun. Nothing half-written may load, the rerun must succeed, and its result must equal an
uninterrupted run's. Trials are bounded (two per command) and the kill points seeded, so a
failure reproduces."""

from __future__ import annotations

import functools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from fusionservo.data.dataset import DatasetError, load
from fusionservo.learn.run_folder import RunError, load_pt
from fusionservo.maps.store import load_maps

from test_learning_fixtures import make_dataset

TRAIN = ["--preset", "cpu", "--arch", "ribeiro", "--input-size", "32", "--batch-size", "8",
         "--pairs-per-epoch", "32", "--epochs", "3", "--quiet"]
SIGNALS = (signal.SIGKILL, signal.SIGTERM)


def cli(args: list[str], **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    return subprocess.Popen([sys.executable, "-m", "fusionservo.cli", *map(str, args)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, **kw)


def lock_file(out: Path) -> Path:
    """The lock a command holds while it writes ``out`` (``fusionservo._folders.lock_path``)."""
    return out.parent / f".{out.name}.lock"


def _wait_for(p: subprocess.Popen, lock: Path, timeout: float = 600) -> float:
    """Seconds until ``lock`` appears (the command has started writing), or the process ends."""
    t0 = time.perf_counter()
    while not lock.exists() and p.poll() is None and time.perf_counter() - t0 < timeout:
        time.sleep(0.002)
    return time.perf_counter() - t0


def finish(args: list[str], lock: Path | None = None) -> tuple[float, float]:
    """Runs a command to the end: (seconds until it took ``lock``, seconds in all)."""
    t0 = time.perf_counter()
    p = cli(args)
    t_lock = _wait_for(p, lock) if lock is not None else 0.0
    _, err = p.communicate(timeout=600)
    assert p.returncode == 0, err
    return t_lock, time.perf_counter() - t0


def killed(args: list[str], lock: Path, after: float, sig: int) -> bool:
    """Starts the command, waits until it writes (holds ``lock``), then ``after`` seconds, and sends
    ``sig``; the command must have been killed by it (SIGTERM: our clean exit 143). False if it
    finished before the kill point (then its output is whole and the caller compares it)."""
    p = cli(args)
    _wait_for(p, lock)
    try:
        p.wait(timeout=after)
    except subprocess.TimeoutExpired:
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)
        if p.returncode == 0 and not err:
            # The signal met a process already done (exited, or past main()'s handler: CPython then
            # drops a SIGTERM its C handler had caught); its output is whole, which the caller checks.
            return False
        # SIGTERM: 143 is our clean stop; -15 means it landed after main() had returned and put the
        # default handler back (the work was done), which the rerun check covers as well.
        assert p.returncode in ((-signal.SIGKILL,) if sig == signal.SIGKILL else (143, -signal.SIGTERM)), err
        return True
    assert p.returncode == 0, p.stderr.read()
    return False


def kill_somewhere(start, after: float, sig: int):
    """Kills a run at ``after`` seconds past its lock; a run that beats the kill point (a loaded
    machine makes the reference slower than the victim) is tried again with a fresh output at an
    earlier point, down to the moment the lock appears. ``start(attempt)`` gives (args, lock, out);
    returns the ``out`` of the run that was killed."""
    for attempt, wait in enumerate((after, after / 4, 0.0)):
        args, lock, out = start(attempt)
        if killed(args, lock, wait, sig):
            return out
    pytest.fail(f"{args[0]} finished before every kill point")


def fresh_out(args: list, base: Path):
    """``start`` for ``kill_somewhere``: ``args + [OUT]`` with OUT = ``base-ATTEMPT``, locked by OUT's lock."""
    def start(attempt: int):
        out = base.with_name(f"{base.name}-{attempt}")
        return [*args, out], lock_file(out), out
    return start


def kill_points(timing: tuple[float, float], seed: int) -> list[float]:
    """One kill point per signal, uniform over the part of the uninterrupted run that writes."""
    t_lock, t_ref = timing
    return list(np.random.default_rng(seed).uniform(0.0, 0.6 * (t_ref - t_lock), len(SIGNALS)))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("fi") / "ds", n=10, size=32)


def same_dataset(a: Path, b: Path) -> None:
    for name in ("images.npy", "poses.npy", "pairs_train.npy", "pairs_val.npy", "pairs_test.npy"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def kill_and_rerun(args: list, tmp_path: Path, seed: int, summary: str, result, signals=SIGNALS) -> None:
    """Runs ``args + [tmp_path/ref]``, then kills ``args + [OUT]`` once per signal, checks that a
    ``summary`` left behind is whole JSON, reruns it and compares ``result(OUT)`` with the reference's."""
    timing = finish([*args, tmp_path / "ref"], lock_file(tmp_path / "ref"))
    for k, (after, sig) in enumerate(zip(kill_points(timing, seed), signals)):
        out = kill_somewhere(fresh_out(args, tmp_path / f"run{k}"), after, sig)
        if (out / summary).exists():
            json.loads((out / summary).read_text())
        finish([*args, out])
        assert result(out) == result(tmp_path / "ref")


def loads(loader, *args) -> bool:
    """Whether a killed command's output loads (then it must be whole: the caller compares it)."""
    try:
        loader(*args)
    except (DatasetError, RunError, FileNotFoundError):
        return False
    return True


def test_generate(tmp_path):
    args = ["generate", "--n", "60", "--size", "96", "--quiet", "--out"]
    ref = tmp_path / "ref"
    timing = finish([*args, ref], lock_file(ref))
    for k, (after, sig) in enumerate(zip(kill_points(timing, 1), SIGNALS)):
        out = tmp_path / f"run{k}"
        killed([*args, out], lock_file(out), after, sig)
        if sig == signal.SIGTERM:  # a clean stop removes its partial folder itself
            assert not list(tmp_path.glob(f".run{k}.partial-*"))
        if loads(load, out):
            same_dataset(out, ref)
        finish([*args, out])
        same_dataset(out, ref)
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(f".run{k}")) == []


@pytest.fixture(scope="module")
def maps_data(tmp_path_factory):
    # Large enough that SURF takes ≈ 0.25 s once locked (a 10-image dataset took a few ms, which a
    # loaded CI machine's poll of the lock missed entirely).
    return make_dataset(tmp_path_factory.mktemp("fi") / "ds", n=400, size=128)


def test_maps(maps_data, tmp_path):
    ref = tmp_path / "ref"
    shutil.copytree(maps_data.root, ref)
    timing = finish(["maps", "--data", ref, "--kind", "surf", "--quiet"], lock_file(ref / "maps" / "surf"))

    def start(k: int, attempt: int):
        root = tmp_path / f"ds{k}-{attempt}"
        shutil.copytree(maps_data.root, root)
        return ["maps", "--data", root, "--kind", "surf", "--quiet"], lock_file(root / "maps" / "surf"), root

    for k, (after, sig) in enumerate(zip(kill_points(timing, 2), SIGNALS)):
        root = kill_somewhere(functools.partial(start, k), after, sig)
        if loads(load_maps, root, "surf"):
            assert np.array_equal(load_maps(root, "surf").maps, load_maps(ref, "surf").maps)
        finish(["maps", "--data", root, "--kind", "surf", "--quiet"])
        assert np.array_equal(load_maps(root, "surf").maps, load_maps(ref, "surf").maps)
        assert [p.name for p in (root / "maps").iterdir()] == ["surf"]


def test_train(data, tmp_path):
    timing = finish(["train", "--data", data.root, *TRAIN, "--out", tmp_path / "ref"], lock_file(tmp_path / "ref"))
    want = torch.load(tmp_path / "ref" / "checkpoint.pt", weights_only=True)["model"]
    for k, (after, sig) in enumerate(zip(kill_points(timing, 3), SIGNALS)):
        out = kill_somewhere(fresh_out(["train", "--data", data.root, *TRAIN, "--out"], tmp_path / f"run{k}"), after, sig)
        if (out / "checkpoint.pt").exists():
            load_pt(out / "checkpoint.pt", "checkpoint")  # whole, or not there
        resume = ["--resume"] if (out / "config.json").exists() else []
        finish(["train", "--data", data.root, *TRAIN, *resume, "--out", out])
        got = torch.load(out / "checkpoint.pt", weights_only=True)["model"]
        assert all(torch.equal(got[key], value) for key, value in want.items())
        assert not list(out.glob(".*"))


def test_ablate(data, tmp_path):
    grid = tmp_path / "grid.json"
    grid.write_text(json.dumps({"base": {"data": str(data.root), "preset": "cpu", "arch": "ribeiro", "input_size": 32,
                                         "batch_size": 8, "train_pairs_per_epoch": 16, "val_pairs": 8, "epochs": 1},
                                "configs": [{"name": "a"}, {"name": "b", "lr": 3e-4}]}))
    args = ["ablate", "--grid", grid, "--seeds", "0", "--max-pairs", "16", "--quiet", "--out"]

    def rows(out: Path) -> list:
        return [[s["rel_rmse"] for s in r["seeds"]] for r in json.loads((out / "ablation.json").read_text())["rows"]]

    kill_and_rerun(args, tmp_path, 4, "ablation.json", rows)


def servo_files(out: Path) -> set[str]:
    return {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file() and not p.name.startswith(".")}


def test_servo(tmp_path):
    args = ["servo", "--controller", "pbvs", "--controller", "ibvs", "--episodes", "4", "--max-steps", "80",
            "--size", "64", "--quiet", "--out"]

    def episodes(out: Path) -> list:
        return [(e["controller"], e["final_translation_error_m"], e["final_rotation_error_rad"]) for e in
                json.loads((out / "summary.json").read_text())["episodes"]]

    kill_and_rerun(args, tmp_path, 5, "summary.json", lambda out: (episodes(out), servo_files(out)))


def test_demo(tmp_path):
    # One kill (SIGTERM, the cleaner path's harder case: it must write what it has and exit 143).
    kill_and_rerun(["demo", "--quick", "--quiet", "--out"], tmp_path, 6, "summary.json",
                   lambda out: json.loads((out / "summary.json").read_text())["servo"], signals=(signal.SIGTERM,))


def test_demos(tmp_path):
    import hashlib

    args = ["demos", "--task", "stack-block", "--frames", "90", "--size", "48x96", "--quiet", "--out"]

    def digest(out: Path) -> str:
        files = sorted(p for p in out.rglob("*.npy"))
        return hashlib.sha256(b"".join(p.read_bytes() for p in files)).hexdigest() + str([p.name for p in files])

    kill_and_rerun(args, tmp_path, 7, "demos.json", digest)


def test_se3_train(tmp_path):
    from fusionservo.data.demos import DemoSettings, generate_demos

    demos = generate_demos(tmp_path / "demos", "flip-box", DemoSettings(size=(40, 96), frames=24), progress=False).root
    args = ["se3", "train", "--demos", demos, "--epochs", "3", "--batch-size", "4", "--quiet", "--out"]
    timing = finish([*args, tmp_path / "ref"], lock_file(tmp_path / "ref"))
    want = torch.load(tmp_path / "ref" / "model.pt", weights_only=True)["model"]
    for k, (after, sig) in enumerate(zip(kill_points(timing, 8), SIGNALS)):
        out = kill_somewhere(fresh_out(args, tmp_path / f"run{k}"), after, sig)
        if (out / "checkpoint.pt").exists():
            load_pt(out / "checkpoint.pt", "se3-checkpoint")  # whole, or not there
        resume = ["--resume"] if (out / "se3.json").exists() else []
        finish([*args[:-1], *resume, "--out", out])
        got = torch.load(out / "model.pt", weights_only=True)["model"]
        assert all(torch.equal(got[key], value) for key, value in want.items())
        assert not list(out.glob(".*"))
