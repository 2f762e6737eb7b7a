"""Output folders a command owns: what kind a folder is (read from its metadata), the check
that ``--out`` may be written (``--overwrite`` replaces only a folder of the command's own
kind), and an exclusive lock per output folder that dies with the process holding it."""

from __future__ import annotations

import errno
import fcntl
import glob
import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

#: Folder kinds: the metadata file that marks each and the keys it must hold.
KINDS: dict[str, tuple[str, tuple[str, ...]]] = {
    "dataset": ("dataset.json", ("format_version", "n_images", "label_law")),
    "maps": ("maps.json", ("format_version", "kind", "params")),
    "run": ("config.json", ("format_version", "kind", "config")),
    "servo report": ("summary.json", ("scenario", "settings", "episodes", "aggregate")),
    "demo report": ("summary.json", ("budget", "stages", "servo")),
    "ablation": ("ablation.json", ("rows",)),
    "demonstrations": ("demos.json", ("format_version", "task", "demos")),
    "se3 run": ("se3.json", ("format_version", "mode", "config")),
    "imitation": ("summary.json", ("format_version", "command", "workcell", "errors")),
    "live run": ("summary.json", ("format_version", "command", "camera", "robot", "controller")),
}
#: Hidden file a command writes first into a folder it fills over a long job (a report, an
#: ablation), so that an interrupted folder is still recognized as its own by the rerun.
MARKER = ".fusionservo-kind"


def folder_kind(path: str | os.PathLike) -> str | None:
    """The kind of the fusionservo folder at ``path`` (a key of :data:`KINDS`), or ``None``."""
    path = Path(path)
    marker = path / MARKER
    if marker.is_file():
        try:
            text = marker.read_text().strip()
        except (OSError, UnicodeDecodeError):
            text = ""
        if text in KINDS:
            return text
    for kind, (name, keys) in KINDS.items():
        meta = path / name
        if not meta.is_file():
            continue
        try:
            obj = json.loads(meta.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError, OSError):
            continue
        if isinstance(obj, dict) and all(k in obj for k in keys):
            return kind
    return None


def check_out_path(out: str | os.PathLike, what: str = "--out") -> Path:
    """``out`` as a path that is, or can become, a folder: not a file, and under no file."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{what} {out} is a file; expected a folder (new, empty or one this command wrote)")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{what} {out} is under {parent}, which is a file; choose a folder path")
            break
    return out


def check_replaceable(out: str | os.PathLike, kind: str, overwrite: bool, what: str = "--out") -> bool:
    """Whether ``out`` already holds a folder of ``kind``; raises ``ValueError`` if it holds anything
    else (``overwrite`` never replaces a folder of another kind, nor a folder of the user's files)."""
    out = check_out_path(out, what)
    if not out.exists():
        return False
    found = folder_kind(out)
    if found == kind:
        return True
    entries = sorted(p.name for p in out.iterdir() if p.name != MARKER)  # hidden files are the user's too
    if not entries and found is None:
        return False
    shown = ", ".join(entries[:3]) + (", …" if len(entries) > 3 else "")
    holds = f"a fusionservo {found}" if found else f"files that are not a fusionservo {kind} ({shown})"
    fix = " (--overwrite replaces only a " + kind + ")" if overwrite else ""
    raise ValueError(f"{what} {out} holds {holds}; choose a new or empty folder{fix}")


def mark(out: str | os.PathLike, kind: str) -> None:
    """Marks the folder ``out`` (created if needed) as a fusionservo ``kind`` before a long job fills it."""
    if kind not in KINDS:
        raise ValueError(f"unknown folder kind {kind!r}; expected one of {tuple(KINDS)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text(kind + "\n")


def lock_path(out: Path) -> Path:
    """The lock file of the output folder ``out``: hidden, beside it (the folder may be renamed into place)."""
    return out.parent / f".{out.name}.lock"


@contextmanager
def output_lock(out: str | os.PathLike, what: str = "--out") -> Iterator[None]:
    """Holds an exclusive lock on writing ``out`` for the block; a second writer gets a clear
    ``ValueError``. The kernel drops the lock when the holder dies, so a killed run never blocks
    the next one."""
    out = check_out_path(out, what).resolve()  # one lock per folder, whatever path names it
    out.parent.mkdir(parents=True, exist_ok=True)
    path = lock_path(out)
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:  # its message names the hidden lock file, not the user's folder
            raise OSError(f"{what} {out} cannot be written: {e.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = _read_pid(fd)
            os.close(fd)
            if e.errno in (errno.EAGAIN, errno.EACCES):
                by = f" (pid {holder})" if holder else ""
                raise ValueError(f"{what} {out} is being written by another fusionservo process{by}; "
                                 "wait for it to finish or choose another folder") from None
            raise
        # The previous holder may have unlinked the file between our open and our lock: retry on the new one.
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        yield
    finally:
        path.unlink(missing_ok=True)
        os.close(fd)


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode().strip()
        return int(text) if text.isdigit() else None
    except OSError:
        return None


def clear_leftovers(out: Path) -> None:
    """Removes what a killed writer of ``out`` left beside it: staged (``.NAME.partial-*``) and
    replaced (``.NAME.old-*``) folders. Call it while holding :func:`output_lock`."""
    for pattern in (f".{glob.escape(out.name)}.partial-*", f".{glob.escape(out.name)}.old-*"):
        for stale in out.parent.glob(pattern):
            shutil.rmtree(stale, ignore_errors=True)


def clear_stale_writes(folder: Path) -> None:
    """Removes the hidden ``.*.tmp`` files that :func:`~fusionservo._io.atomic_file` writes inside
    ``folder`` and a killed run left there (a checkpoint or JSON cut short). Call it while
    holding :func:`output_lock`."""
    for stale in folder.glob(".*.????????.tmp"):  # atomic_file's names only: .NAME.<8 hex>.tmp
        stale.unlink(missing_ok=True)
