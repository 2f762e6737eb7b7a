"""``fusionservo --version``, ``fusionservo.__version__`` and ``fusionservo doctor``, against the
files and probes they report on (pyproject.toml, Cargo.toml, /proc/cpuinfo, the packages)."""

from __future__ import annotations

import importlib.metadata
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

import fusionservo
from fusionservo.cli import main
from fusionservo.doctor import CPU_FLAGS, cpu_flags

tomllib = pytest.importorskip("tomllib")  # Python ≥ 3.11
ROOT = Path(__file__).resolve().parents[1]


def test_version_is_pyproject_and_cargo_version(capsys):
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    cargo = tomllib.loads((ROOT / "Cargo.toml").read_text())["workspace"]["package"]["version"]
    assert fusionservo.__version__ == version == cargo
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"fusionservo {version}"


def test_version_from_the_console_script_without_a_subcommand():
    done = subprocess.run([sys.executable, "-m", "fusionservo.cli", "--version"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"fusionservo {importlib.metadata.version('fusionservo')}"


def test_cpu_flags_parse_a_cpuinfo_file(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Example CPU\nflags\t\t: fpu sse4_2 avx avx2 avx512f amx_tile\n\n"
                    "processor\t: 1\nmodel name\t: Example CPU\nflags\t\t: fpu sse4_2 avx avx2 avx512f amx_tile\n")
    got = cpu_flags(info)
    assert got["model"] == "Example CPU"
    assert {f for f, on in got["flags"].items() if on} == {"sse4_2", "avx", "avx2", "avx512f", "amx_tile"}
    assert set(got["flags"]) == set(CPU_FLAGS)
    assert cpu_flags(tmp_path / "none")["flags"] == {}


def test_doctor_json_matches_the_machine(capsys):
    assert main(["doctor", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    import cv2
    import numpy
    import onnxruntime
    import torch

    assert r["packages"]["fusionservo"] == fusionservo.__version__
    assert r["packages"]["numpy"] == numpy.__version__
    assert torch.__version__.startswith(r["packages"]["torch"])  # the wheel's local tag (+cpu, +cu…) is not in the metadata
    assert r["opencv"]["version"] == cv2.__version__
    assert r["onnxruntime"]["providers"] == onnxruntime.get_available_providers()
    assert r["torch"]["cuda_available"] == torch.cuda.is_available()
    assert len(r["torch"]["cuda_devices"]) == (torch.cuda.device_count() if torch.cuda.is_available() else 0)
    assert r["torch"]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        flags = set(re.search(r"^flags\s*:(.*)$", cpuinfo.read_text(), re.M).group(1).split())
        assert r["cpu"]["flags"] == {f: f in flags for f in CPU_FLAGS}
    loc = r["locations"]
    assert loc["sys_prefix"] == sys.prefix and loc["python"] == sys.executable
    assert Path(loc["package"]) == Path(fusionservo.__file__).parent


def test_doctor_text_block(capsys, monkeypatch):
    monkeypatch.setenv("CARGO_TARGET_DIR", "/somewhere/target")
    monkeypatch.delenv("FUSIONSERVO_VENV", raising=False)
    assert main(["doctor"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"fusionservo {fusionservo.__version__}\n")
    for needle in ("python ", "torch ", "onnxruntime ", "opencv ", "cpu flags ", "gpu ",
                   "CARGO_TARGET_DIR = /somewhere/target", f"FUSIONSERVO_VENV = {Path.home() / '.cache/fusionservo/venv'}"):
        assert needle in out, needle


@pytest.mark.parametrize("argv", [["doctor", "--bad"], ["--versions"]])
def test_doctor_usage_errors_exit_2(argv, capsys):
    assert main(argv) == 2
    assert "error:" in capsys.readouterr().err
