"""``fusionservo doctor``: what a bug report needs — versions, CPU features, GPUs, where things live.

Each probe catches its own failure and reports it as text, so a broken install still yields a
report (the point of the command is to describe a machine where something does not work).
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import os
import platform
import sys
from pathlib import Path

#: Distributions whose installed versions are reported (the wheel's runtime dependencies that matter most).
PACKAGES = ("fusionservo", "numpy", "torch", "torchvision", "onnxruntime", "opencv-python-headless", "scipy",
            "scikit-image", "matplotlib")

#: CPU flags of /proc/cpuinfo that decide which kernels torch, onnxruntime and OpenCV pick.
CPU_FLAGS = ("sse4_2", "avx", "avx2", "fma", "f16c", "avx512f", "avx512bw", "avx512vl", "avx512_vnni", "avx512_bf16",
             "avx512_fp16", "amx_tile", "amx_bf16", "amx_int8")


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def cpu_flags(cpuinfo: str | os.PathLike = "/proc/cpuinfo") -> dict:
    """``{"model": str | None, "flags": {flag: bool}}`` for :data:`CPU_FLAGS`, from the first
    processor of ``cpuinfo`` (Linux); ``flags`` is empty where the file does not exist."""
    path = Path(cpuinfo)
    if not path.is_file():
        return {"model": platform.processor() or None, "flags": {}}
    model, flags = None, set()
    for line in path.read_text(errors="replace").splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and model is None:
            model = value.strip()
        elif key == "flags":
            flags = set(value.split())
            break  # every processor lists the same flags
    return {"model": model, "flags": {f: f in flags for f in CPU_FLAGS}}


def _torch() -> dict:
    try:
        torch = importlib.import_module("torch")
    except Exception as e:  # a broken torch is exactly what the report must show
        return {"error": f"{type(e).__name__}: {e}"}
    cuda = torch.cuda.is_available()
    return {"cpu_capability": torch.backends.cpu.get_cpu_capability(), "threads": torch.get_num_threads(),
            "cuda_build": torch.version.cuda, "cuda_available": cuda, "cuda_devices":
            [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())] if cuda else []}


def _onnxruntime() -> dict:
    try:
        ort = importlib.import_module("onnxruntime")
    except Exception as e:
        return {"error": f"{type(e).__name__}: {e}"}
    return {"providers": ort.get_available_providers()}


def _opencv() -> dict:
    try:
        cv2 = importlib.import_module("cv2")
    except Exception as e:
        return {"error": f"{type(e).__name__}: {e}"}
    return {"version": cv2.__version__, "threads": cv2.getNumThreads()}


def locations() -> dict:
    """Where the package, the virtual environment and the Rust build live (the defaults of ``scripts/run.sh``)."""
    import fusionservo

    home = Path.home()
    core = importlib.util.find_spec("fusionservo._core")
    return {
        "package": str(Path(fusionservo.__file__).parent),
        "extension": core.origin if core else None,
        "python": sys.executable,
        "sys_prefix": sys.prefix,
        "in_virtual_environment": sys.prefix != sys.base_prefix,
        "VIRTUAL_ENV": os.environ.get("VIRTUAL_ENV"),
        "FUSIONSERVO_VENV": os.environ.get("FUSIONSERVO_VENV", str(home / ".cache" / "fusionservo" / "venv")),
        "CARGO_TARGET_DIR": os.environ.get("CARGO_TARGET_DIR", str(home / ".cache" / "fusionservo" / "target")),
    }


def report() -> dict:
    """The whole report as plain data (what ``fusionservo doctor --json`` prints)."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {
        "python": {"version": platform.python_version(), "implementation": platform.python_implementation()},
        "platform": {"system": platform.system(), "release": platform.release(), "machine": platform.machine()},
        "packages": {d: _version(d) for d in PACKAGES},
        "cpu": {**cpu_flags(), "usable_cores": cpus},
        "torch": _torch(),
        "onnxruntime": _onnxruntime(),
        "opencv": _opencv(),
        "locations": locations(),
    }


def format_report(r: dict) -> str:
    """The report as the text block to paste into a bug report."""
    t, ort = r["torch"], r["onnxruntime"]
    on = [f for f, present in r["cpu"]["flags"].items() if present]
    off = [f for f, present in r["cpu"]["flags"].items() if not present]
    if "error" in t:
        gpu = f"torch unavailable ({t['error']})"
    else:
        gpu = (f"CUDA {', '.join(t['cuda_devices'])}" if t["cuda_available"] else "no CUDA device visible to torch") \
              + f" (torch built for CUDA {t['cuda_build']})"
    lines = [
        f"fusionservo {r['packages']['fusionservo']}",
        f"python      {r['python']['version']} ({r['python']['implementation']}) on {r['platform']['system']} "
        f"{r['platform']['release']} {r['platform']['machine']}",
        "packages    " + ", ".join(f"{d} {v or 'not installed'}" for d, v in r["packages"].items() if d != "fusionservo"),
        f"cpu         {r['cpu']['model'] or 'unknown model'}, {r['cpu']['usable_cores']} usable cores",
        f"cpu flags   present: {' '.join(on) or '-'}; absent: {' '.join(off) or '-'}",
        "torch       " + (t["error"] if "error" in t else f"cpu capability {t['cpu_capability']}, {t['threads']} threads"),
        f"gpu         {gpu}",
        "onnxruntime " + (ort["error"] if "error" in ort else "providers " + ", ".join(ort["providers"])),
        "opencv      " + (r["opencv"]["error"] if "error" in r["opencv"] else
                          f"{r['opencv']['version']}, {r['opencv']['threads']} threads"),
    ]
    lines += [f"{k} = {v}" for k, v in r["locations"].items()]
    return "\n".join(lines)
