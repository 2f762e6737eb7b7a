"""Shared plumbing: input checks with clear messages, JSON reading, and files and folders written
atomically (a reader never sees half a file, a crash never leaves one under the final name)."""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np


#: A name that is safe as a folder name: letters, digits and ``- _ . +``, not first (map variants, ablation configs).
SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")


def as_float_array(x: object, name: str) -> np.ndarray:
    """``x`` as a float64 array, rejecting non-numeric dtypes (bool included) and NaN or infinite entries."""
    a = np.asarray(x)
    if a.dtype == np.bool_:
        # True/False read as 1/0 would pass for coordinates: almost always a mask passed by mistake.
        raise ValueError(f"{name} must be a numeric array, got booleans (dtype bool); convert them explicitly if meant as 0/1")
    if a.dtype == object or not np.issubdtype(a.dtype, np.number):
        raise ValueError(f"{name} must be a numeric array, got dtype {a.dtype}")
    if np.iscomplexobj(a):
        raise ValueError(f"{name} must be real, got dtype {a.dtype}")
    a = a.astype(np.float64, copy=False)
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"{name} must be finite, got {a[tuple(bad)]} at index {tuple(int(i) for i in bad)}")
    return a


def split_trailing(a: np.ndarray, trailing: Sequence[tuple[int, ...]], name: str) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Splits ``a.shape`` into (leading batch shape, trailing item shape), the latter one of ``trailing``."""
    for t in trailing:
        if a.ndim >= len(t) and a.shape[a.ndim - len(t):] == t:
            return a.shape[: a.ndim - len(t)], t
    wanted = " or ".join("(..., " + ", ".join(map(str, t)) + ")" for t in trailing)
    raise ValueError(f"{name} must have shape {wanted}, got {a.shape}")


#: Most dimensions a batched input may have: ``np.broadcast_shapes`` raises ``RuntimeError`` beyond 32.
MAX_BATCH_DIMS = 32


def batch(arrays: Sequence[tuple[object, Sequence[tuple[int, ...]], str]]) -> tuple[tuple[int, ...], list[np.ndarray]]:
    """Validates several batched inputs and broadcasts their leading dimensions together.

    Each entry is ``(value, allowed trailing shapes, name)``. Returns the common leading shape and
    each input as a C-contiguous float64 array of shape ``(N, prod(trailing))``.
    """
    parsed = []
    for value, trailing, name in arrays:
        a = as_float_array(value, name)
        if a.ndim > MAX_BATCH_DIMS:
            raise ValueError(f"{name} must have at most {MAX_BATCH_DIMS} dimensions, got {a.ndim} (shape {a.shape})")
        lead, item = split_trailing(a, trailing, name)
        parsed.append((a, lead, item, name))
    try:
        lead = np.broadcast_shapes(*(p[1] for p in parsed))
    except ValueError:
        shapes = ", ".join(f"{name} {a.shape}" for a, _, _, name in parsed)
        raise ValueError(f"batch dimensions do not broadcast: {shapes}") from None
    flat = [
        np.ascontiguousarray(np.broadcast_to(a, lead + item).reshape(-1, int(np.prod(item)) if item else 1))
        for a, _, item, _ in parsed
    ]
    return lead, flat


def positive(value: float, name: str) -> float:
    """``value`` as a finite float > 0 (not a bool)."""
    try:
        v = float(value) if not isinstance(value, (bool, np.bool_)) else None
    except (TypeError, ValueError):
        v = None
    if v is None or not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {repr(value) if isinstance(value, str) else value if v is None else v}")
    return v


def check_rgb(image: object, what: str = "image") -> np.ndarray:
    """``image`` as a C-contiguous non-empty H×W×3 uint8 array, else a ``ValueError`` saying what it is."""
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        hint = ""
        if a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 1):
            hint = " (it must be RGB, not a grayscale image)"
        elif a.ndim == 3 and a.shape[2] == 4:
            hint = " (it must be RGB, not RGBA: drop or composite the alpha channel)"
        raise ValueError(f"{what} must be H×W×3 uint8, got shape {a.shape} dtype {a.dtype}{hint}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{what} must be non-empty, got shape {a.shape}")
    return np.ascontiguousarray(a)


def rgb_to_grey(rgb: object, what: str = "image") -> np.ndarray:
    """H×W×3 uint8 RGB → H×W uint8 grey, ITU-R BT.601 luma (``cv2.cvtColor(…, COLOR_RGB2GRAY)``,
    as MATLAB's ``rgb2gray``: seed 001 Alg. 1, step 1)."""
    import cv2

    return cv2.cvtColor(check_rgb(rgb, what), cv2.COLOR_RGB2GRAY)


def read_json(path, missing: str, invalid: type[Exception] = ValueError):
    """The JSON document at ``path``: ``FileNotFoundError(missing)`` if absent, ``invalid`` if not JSON."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(missing)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise invalid(f"{path} is not valid JSON: {e}") from None


@contextmanager
def staged_folder(out: Path) -> Iterator[Path]:
    """Yields an empty hidden folder beside ``out``; on success it replaces ``out``, on any error
    (or interruption) it is removed, so a half-written folder never carries the final name.
    Leftovers of killed runs are the caller's to clear (``_folders.clear_leftovers``, under the
    folder's lock)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial-{uuid.uuid4().hex[:8]}"
    try:
        tmp.mkdir()
        yield tmp
        if out.exists():
            trash = out.parent / f".{out.name}.old-{uuid.uuid4().hex[:8]}"
            out.rename(trash)
            tmp.rename(out)
            shutil.rmtree(trash)
        else:
            tmp.rename(out)
    except OSError as e:  # it names the hidden folder; the user knows the one they asked for
        shutil.rmtree(tmp, ignore_errors=True)
        raise OSError(e.errno, f"cannot write {out}: {e.strerror or e}") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def sha256_file(path: str | os.PathLike) -> str:
    """Hex SHA-256 of the file at ``path``, read in 8 MiB blocks (datasets, exported models, weights)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 23):
            h.update(block)
    return h.hexdigest()


@contextmanager
def atomic_file(path: str | os.PathLike) -> Iterator:
    """Yields a binary file to write; on success it is fsynced and replaces ``path`` (a reader
    never sees half a file), on any error it is removed and an ``OSError`` names ``path``, not
    the hidden temporary file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise OSError(e.errno, f"cannot write {path}: {e.strerror or e}") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Writes ``data`` to ``path`` atomically (:func:`atomic_file`)."""
    with atomic_file(path) as f:
        f.write(data)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Text version of :func:`write_bytes_atomic` (UTF-8)."""
    write_bytes_atomic(path, text.encode())


def json_safe(obj):
    """``obj`` with every NaN or infinite float replaced by ``None`` (JSON has no NaN; a channel with
    constant targets has no R², an episode that never reached 1 cm has no time to it)."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)) and not np.isfinite(obj):
        return None
    return obj


def write_json_atomic(path: str | os.PathLike, obj: object, default=None) -> None:
    """JSON version of :func:`write_bytes_atomic`, indented, with a final newline; strict JSON
    (NaN and infinities are written as ``null``, which every reader accepts)."""
    write_text_atomic(path, json.dumps(json_safe(obj), indent=2, default=default, allow_nan=False) + "\n")
