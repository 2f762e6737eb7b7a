"""Eye-in-hand calibration: the camera mount ``eTc`` (camera frame → flange frame) from recorded
pairs of flange poses ``bTe`` (flange → robot base, as the controller reports them) and
calibration-target poses ``cTt`` (target → camera, e.g. ``cv2.solvePnP`` on a chessboard).

With the target fixed in the base frame, every two pairs i, j give ``A·X = X·B`` with
``A = bTe_j⁻¹·bTe_i`` (the flange's motion), ``B = cTt_j·cTt_i⁻¹`` (the camera's) and ``X = eTc``.
OpenCV's ``cv2.calibrateHandEye`` solves it with five methods; :func:`calibrate` runs any of them
side by side and measures how well each ``X`` satisfies ``A·X = X·B`` over all pairs of pairs.
The result is the simulator's ``flangeTcamera`` (``LoopSettings.ur5_hand_eye``): the same
transform, in the same frames (camera frame OpenCV's, metres).
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np

from .._io import as_float_array

#: OpenCV's solvers by the name the CLI takes, in OpenCV's order.
METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")
#: Largest deviation of ``RᵀR`` from I (and of the last row from (0, 0, 0, 1)) a pose may have.
RIGID_TOL = 1e-6
#: Relative rotations smaller than this (rad) carry no axis; two axes closer than this are parallel.
MIN_ROTATION = math.radians(1.0)


def _method_flag(name: str) -> int:
    import cv2

    return {"tsai": cv2.CALIB_HAND_EYE_TSAI, "park": cv2.CALIB_HAND_EYE_PARK, "horaud": cv2.CALIB_HAND_EYE_HORAUD,
            "andreff": cv2.CALIB_HAND_EYE_ANDREFF, "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS}[name]


def _check_transforms(t: object, name: str) -> np.ndarray:
    a = as_float_array(t, name)
    if a.ndim != 3 or a.shape[1:] != (4, 4):
        raise ValueError(f"{name} must be N×4×4 homogeneous transforms, got shape {a.shape}")
    for i, m in enumerate(a):
        r = m[:3, :3]
        off = np.abs(r.T @ r - np.eye(3)).max()
        if off > RIGID_TOL or np.linalg.det(r) < 0 or np.abs(m[3] - (0, 0, 0, 1)).max() > RIGID_TOL:
            raise ValueError(f"{name}[{i}] is not a rigid transform (|RᵀR − I| = {off:.2e}, det R = {np.linalg.det(r):.6f}, "
                             f"last row {m[3].tolist()}); expected a rotation (tolerance {RIGID_TOL}) and last row 0, 0, 0, 1")
    return a


def _one(t: object, name: str) -> np.ndarray:
    """A single 4×4 rigid transform."""
    a = as_float_array(t, name)
    if a.shape != (4, 4):
        raise ValueError(f"{name} must be a 4×4 homogeneous transform, got shape {a.shape}")
    return _check_transforms(a[None], name)[0]


def _angle(r: np.ndarray) -> np.ndarray:
    """Rotation angles (rad) of rotation matrices ``(..., 3, 3)``."""
    return np.arccos(np.clip((np.trace(r, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0))


def _axis(r: np.ndarray) -> np.ndarray:
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return v / max(np.linalg.norm(v), 1e-300)


def check_pairs(b_T_e: object, c_T_t: object) -> tuple[np.ndarray, np.ndarray]:
    """The pairs as two float64 ``(N, 4, 4)`` arrays, or ``ValueError`` saying what is wrong: other
    shapes, N < 3, NaN, a non-rigid matrix, or flange motions that turn about one axis only (the
    mount's rotation about that axis is then undetermined)."""
    b_T_e, c_T_t = _check_transforms(b_T_e, "b_T_e"), _check_transforms(c_T_t, "c_T_t")
    if len(b_T_e) != len(c_T_t):
        raise ValueError(f"b_T_e and c_T_t must hold one pose per pair, got {len(b_T_e)} and {len(c_T_t)}")
    if len(b_T_e) < 3:
        raise ValueError(f"hand-eye calibration needs at least 3 pairs (2 motions with non-parallel rotation axes), got {len(b_T_e)}")
    motions = [np.linalg.inv(b_T_e[0]) @ m for m in b_T_e[1:]]
    axes = [_axis(m[:3, :3]) for m in motions if _angle(m[:3, :3]) > MIN_ROTATION]
    if not any(np.linalg.norm(np.cross(a, b)) > math.sin(MIN_ROTATION) for a, b in itertools.combinations(axes, 2)):
        raise ValueError(f"the flange poses must rotate about at least two non-parallel axes (by > {math.degrees(MIN_ROTATION):g}°); "
                         f"{len(axes)} of the {len(motions)} motions from pair 0 rotate, all about one axis")
    return b_T_e, c_T_t


def solve(b_T_e: object, c_T_t: object, method: str = "tsai") -> np.ndarray:
    """The mount ``eTc`` (4×4) by ``cv2.calibrateHandEye`` with ``method`` (one of :data:`METHODS`)."""
    import cv2

    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    b_T_e, c_T_t = check_pairs(b_T_e, c_T_t)
    r, t = cv2.calibrateHandEye(b_T_e[:, :3, :3], b_T_e[:, :3, 3:], c_T_t[:, :3, :3], c_T_t[:, :3, 3:], method=_method_flag(method))
    x = np.eye(4)
    x[:3, :3], x[:3, 3] = r, t.ravel()
    return x


def residuals(b_T_e: object, c_T_t: object, e_T_c: object) -> dict:
    """How well ``X = e_T_c`` fits the pairs, in mm and degrees.

    ``ax_xb``: RMS and largest rotation and translation of ``(A·X)⁻¹·X·B`` over every two pairs
    (zero for the exact mount on exact data). ``target_in_base``: RMS spread of the target's pose
    ``bTe·X·cTt`` about the first pair's (the target stood still, so it is zero for exact data).
    """
    b_T_e, c_T_t = check_pairs(b_T_e, c_T_t)
    x = _one(e_T_c, "e_T_c")
    i, j = np.array(list(itertools.combinations(range(len(b_T_e)), 2))).T
    a = np.linalg.inv(b_T_e[j]) @ b_T_e[i]
    b = c_T_t[j] @ np.linalg.inv(c_T_t[i])
    e = np.linalg.inv(a @ x) @ (x @ b)
    rot, trans = np.degrees(_angle(e[:, :3, :3])), 1000 * np.linalg.norm(e[:, :3, 3], axis=1)
    target = b_T_e @ x @ c_T_t
    d = np.linalg.inv(target[0]) @ target
    spread_r, spread_t = np.degrees(_angle(d[:, :3, :3])), 1000 * np.linalg.norm(d[:, :3, 3], axis=1)
    rms = lambda v: float(np.sqrt(np.mean(v ** 2)))  # noqa: E731
    return {"ax_xb": {"motions": int(len(e)), "rms_rotation_deg": rms(rot), "max_rotation_deg": float(rot.max()),
                      "rms_translation_mm": rms(trans), "max_translation_mm": float(trans.max())},
            "target_in_base": {"rms_rotation_deg": rms(spread_r), "rms_translation_mm": rms(spread_t)}}


def mount_error(e_T_c: object, reference: object) -> dict:
    """Rotation (degrees) and translation (mm) of ``reference⁻¹·e_T_c``: how far a solved mount is
    from a known one (the simulator's, a CAD drawing's)."""
    d = np.linalg.inv(np.asarray(reference, float)) @ np.asarray(e_T_c, float)
    return {"rotation_deg": float(np.degrees(_angle(d[:3, :3]))), "translation_mm": float(1000 * np.linalg.norm(d[:3, 3]))}


def calibrate(b_T_e: object, c_T_t: object, methods: tuple[str, ...] = METHODS, reference: object | None = None) -> dict:
    """Each of ``methods``' mount ``e_T_c`` (4×4 as nested lists) with its :func:`residuals`, and
    its :func:`mount_error` against ``reference`` when one is given; ``best`` names the method with
    the smallest RMS ``A·X = X·B`` translation residual."""
    b_T_e, c_T_t = check_pairs(b_T_e, c_T_t)
    if reference is not None:
        reference = _one(reference, "reference mount")
    out = {}
    for m in methods:
        x = solve(b_T_e, c_T_t, m)
        out[m] = {"e_T_c": x.tolist(), "residuals": residuals(b_T_e, c_T_t, x)}
        if reference is not None:
            out[m]["error_vs_reference"] = mount_error(x, reference)
    best = min(out, key=lambda m: out[m]["residuals"]["ax_xb"]["rms_translation_mm"])
    return {"pairs": int(len(b_T_e)), "methods": out, "best": best, "e_T_c": out[best]["e_T_c"]}


def load_pairs(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Reads a pairs file: ``.npz`` with arrays ``b_T_e`` and ``c_T_t`` (N×4×4 each), or ``.json``
    ``{"b_T_e": [...], "c_T_t": [...]}`` (nested lists); either may hold ``e_T_c_reference`` (4×4),
    a known mount to compare with. Returns ``(b_T_e, c_T_t, reference or None)``, checked."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pairs file {path} does not exist")
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    elif path.suffix == ".json":
        import json

        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path} is not valid JSON: {e}") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path} must hold a JSON object with keys b_T_e and c_T_t, got {type(data).__name__}")
    else:
        raise ValueError(f"pairs file must be .npz or .json, got {path.name}")
    missing = [k for k in ("b_T_e", "c_T_t") if k not in data]
    if missing:
        raise ValueError(f"{path} lacks {missing}; expected b_T_e and c_T_t (N×4×4 each)")
    b_T_e, c_T_t = check_pairs(data["b_T_e"], data["c_T_t"])
    ref = data.get("e_T_c_reference")
    if ref is not None:
        ref = _one(ref, "e_T_c_reference")
    return b_T_e, c_T_t, ref
