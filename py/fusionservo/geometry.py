"""Rigid-body geometry and classical visual-servoing laws (Rust core, vectorized).

Conventions (``shared/CONVENTIONS.md``): metres, radians, seconds. ``aTb`` maps frame-b
coordinates into frame a. A *pose* is a world-frame camera pose ``wTc``, given either as a
6-vector ``(x, y, z, φ, θ, ψ)`` with ``R = Rz(ψ)·Ry(θ)·Rx(φ)`` or as a 4×4 homogeneous
matrix. A *twist* is ``(vx, vy, vz, ωx, ωy, ωz)`` expressed in the current camera frame.

Every function is vectorized over leading batch dimensions (at most 32, which broadcast
together), runs in Rust, releases the GIL and uses all cores on large batches, and raises
:class:`ValueError` for bad input (wrong shape, non-numeric or bool dtype, NaN or infinite values,
non-rigid matrices, a gain λ ≤ 0). No function returns NaN or infinity: finite input so large that
float64 overflows (``so3_exp([1e308, 0, 0])``) raises :class:`ValueError` naming the row, and
there is no other magnitude bound (every finite result is returned).

Which functions take which pose form:

- pose 6-vectors only: :func:`pose_to_matrix`;
- 4×4 matrices only: :func:`matrix_to_pose`, :func:`se3_log`, :func:`integrate_twist`;
- either (``(..., 6)`` or ``(..., 4, 4)``): :func:`label_velocity`,
  :func:`label_velocity_printed`, :func:`pbvs_velocity`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from . import _core
from ._io import as_float_array, batch, positive

__all__ = [
    "euler_to_matrix",
    "matrix_to_euler",
    "pose_to_matrix",
    "matrix_to_pose",
    "so3_exp",
    "so3_log",
    "se3_exp",
    "se3_log",
    "integrate_twist",
    "label_velocity",
    "label_velocity_printed",
    "pbvs_velocity",
    "ibvs_velocity",
    "saturate",
    "plane_homography",
    "DEFAULT_V_MAX",
    "DEFAULT_W_MAX",
    "TWIST_CHANNELS",
]

#: Names of the twist components, in the order of every array, table and file.
TWIST_CHANNELS = ("vx", "vy", "vz", "wx", "wy", "wz")

#: ViSP's camera-simulator speed limits: 1 m/s and π/2 rad/s per component.
DEFAULT_V_MAX = 1.0
DEFAULT_W_MAX = math.pi / 2

_POSE = [(6,), (4, 4)]
_SCALAR: list[tuple[int, ...]] = [()]


def _unary(fn, x: ArrayLike, trailing: tuple[int, ...], name: str, out: tuple[int, ...]) -> np.ndarray:
    lead, (flat,) = batch([(x, [trailing], name)])
    return fn(flat).reshape(lead + out)


def euler_to_matrix(angles: ArrayLike) -> np.ndarray:
    """Rotation matrices ``Rz(ψ)·Ry(θ)·Rx(φ)`` of Euler angles ``(..., 3) = (φ, θ, ψ)`` → ``(..., 3, 3)``."""
    return _unary(_core.euler_to_matrix, angles, (3,), "angles", (3, 3))


def matrix_to_euler(R: ArrayLike) -> np.ndarray:
    """Euler angles ``(φ, θ, ψ)`` of rotation matrices ``(..., 3, 3)`` → ``(..., 3)``.

    θ ∈ [−π/2, π/2], φ and ψ ∈ (−π, π]; at gimbal lock (|θ| = π/2) ψ is set to 0.
    """
    return _unary(_core.matrix_to_euler, R, (3, 3), "R", (3,))


def pose_to_matrix(pose: ArrayLike) -> np.ndarray:
    """4×4 transforms ``(..., 4, 4)`` of pose vectors ``(..., 6) = (x, y, z, φ, θ, ψ)``."""
    return _unary(_core.pose_to_matrix, pose, (6,), "pose", (4, 4))


def matrix_to_pose(T: ArrayLike) -> np.ndarray:
    """Pose vectors ``(..., 6)`` of rigid 4×4 transforms ``(..., 4, 4)``."""
    return _unary(_core.matrix_to_pose, T, (4, 4), "T", (6,))


def so3_exp(theta_u: ArrayLike) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of rotation vectors ``θu`` ``(..., 3)`` (Rodrigues)."""
    return _unary(_core.so3_exp, theta_u, (3,), "theta_u", (3, 3))


def so3_log(R: ArrayLike) -> np.ndarray:
    """Rotation vectors ``θu`` ``(..., 3)``, θ ∈ [0, π], of rotation matrices ``(..., 3, 3)``.

    Exact and stable near θ = 0 and θ = π (the axis then comes from the symmetric part of R).
    """
    return _unary(_core.so3_log, R, (3, 3), "R", (3,))


def se3_exp(xi: ArrayLike) -> np.ndarray:
    """``exp(ξ^)`` ``(..., 4, 4)`` of twists ``ξ = (v, ω)`` ``(..., 6)``."""
    return _unary(_core.se3_exp, xi, (6,), "xi", (4, 4))


def chordal_mean(T: ArrayLike) -> np.ndarray:
    """The chordal mean ``4×4`` of rigid transforms ``(N, 4, 4)``: the rotation nearest the sum of
    their rotations (SVD, det +1), the mean of their translations."""
    T = np.asarray(T, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) == 0:
        raise ValueError(f"T must be (N, 4, 4) transforms with N ≥ 1, got shape {T.shape}")
    u, _, vt = np.linalg.svd(T[:, :3, :3].sum(0))
    out = np.eye(4)
    out[:3, :3] = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    out[:3, 3] = T[:, :3, 3].mean(0)
    return out


def se3_log(T: ArrayLike) -> np.ndarray:
    """Twists ``ξ = (v, ω)`` ``(..., 6)`` with ``exp(ξ^) = T``, |ω| ∈ [0, π], of 4×4 transforms."""
    return _unary(_core.se3_log, T, (4, 4), "T", (6,))


def integrate_twist(T: ArrayLike, twist: ArrayLike, dt: ArrayLike) -> np.ndarray:
    """Moves cameras by a twist in their own frame for ``dt`` seconds: ``T·exp(dt·ξ^)``.

    ``T`` is ``(..., 4, 4)`` (world-frame camera poses), ``twist`` ``(..., 6)``, ``dt`` scalar or
    ``(...)``; the true SE(3) exponential, as ViSP's ``vpExponentialMap::direct``.
    """
    lead, (t, x, d) = batch([(T, [(4, 4)], "T"), (twist, [(6,)], "twist"), (dt, _SCALAR, "dt")])
    return _core.integrate_twist(t, x, d).reshape(lead + (4, 4))


def _gain(lam: ArrayLike) -> np.ndarray:
    """``lam`` as a float array whose gains are all finite and > 0 (λ ≤ 0 stops or reverses a law),
    checked before broadcasting so that an empty batch does not hide a bad gain."""
    a = as_float_array(lam, "lam")
    if (a <= 0).any():
        raise ValueError(f"lam must be a gain > 0, got {a[a <= 0].flat[0]}")
    return a


def _pose_law(current: ArrayLike, desired: ArrayLike, lam: ArrayLike) -> tuple[tuple[int, ...], list[np.ndarray]]:
    return batch([(current, _POSE, "current"), (desired, _POSE, "desired"), (_gain(lam), _SCALAR, "lam")])


def label_velocity(current: ArrayLike, desired: ArrayLike, lam: ArrayLike = 0.25) -> np.ndarray:
    """The project's label law (seed 000 Alg. 3 with the sign correction of CONVENTIONS.md).

    ``(R_Δ, t_h) = Tcurr⁻¹·Tdes``, ``v = +λ(t_h + [t_h]×θu)``, ``ω = +λθu``: the translation error
    obeys ``ṫ_h = −λ t_h`` exactly and θu decays exponentially. ``current`` and ``desired`` are
    poses ``(..., 6)`` or ``(..., 4, 4)``; ``lam`` a gain > 0, scalar or ``(...)``, with no upper
    bound but float64 overflow. Returns twists ``(..., 6)``.
    """
    lead, (c, d, gain) = _pose_law(current, desired, lam)
    return _core.label_velocity(c, d, gain, False).reshape(lead + (6,))


def label_velocity_printed(current: ArrayLike, desired: ArrayLike, lam: ArrayLike = 0.25) -> np.ndarray:
    """Seed 000 Alg. 3 exactly as printed, ``v = −λ(t_h + [t_h]×θu)``, ``ω = −λθu``.

    Kept to show that it diverges: applied as the camera twist it gives ``ṫ_h = +λ t_h``.
    """
    lead, (c, d, gain) = _pose_law(current, desired, lam)
    return _core.label_velocity(c, d, gain, True).reshape(lead + (6,))


def pbvs_velocity(current: ArrayLike, desired: ArrayLike, lam: ArrayLike = 0.72) -> np.ndarray:
    """PBVS of seed 001 eq. 15: ``c*Tc = Tdes⁻¹·Tcurr``, ``v = −λ Rᵀ c*t_c``, ``ω = −λ θu``.

    Straight-line camera path (ViSP's ``vpFeatureTranslation(cdMc)`` + ``vpFeatureThetaU``). The
    default λ = 0.72 is seed 001's tuned gain; seed 000's online loop used 0.25.
    """
    lead, (c, d, gain) = _pose_law(current, desired, lam)
    return _core.pbvs_velocity(c, d, gain).reshape(lead + (6,))


def ibvs_velocity(
    points: ArrayLike,
    desired_points: ArrayLike,
    depths: ArrayLike,
    lam: ArrayLike = 0.25,
    interaction: str = "current",
    desired_depths: ArrayLike | None = None,
) -> np.ndarray:
    """IBVS on normalized image points: ``v = −λ L⁺ (s − s*)``.

    ``points`` and ``desired_points`` are ``(..., P, 2)`` normalized coordinates ``(x, y)``,
    ``depths`` the current depths ``(..., P)``. ``interaction`` picks the interaction matrix as
    ViSP's ``vpServo``: ``"current"`` L(s, Z), ``"desired"`` L(s*, Z*) or ``"mean"``
    ½(L(s, Z) + L(s*, Z*)); the last two need ``desired_depths`` ``(..., P)``. The
    pseudo-inverse drops singular values below 1e-6·σ_max. Returns twists ``(..., 6)``.
    """
    if interaction not in ("current", "desired", "mean"):
        raise ValueError(f"interaction must be 'current', 'desired' or 'mean', got {interaction!r}")
    if interaction != "current" and desired_depths is None:
        raise ValueError(f"interaction={interaction!r} needs desired_depths")
    p = np.asarray(points)
    if p.ndim < 2 or p.shape[-1] != 2 or p.shape[-2] < 1:
        raise ValueError(f"points must have shape (..., P, 2) with P ≥ 1, got {p.shape}")
    n = p.shape[-2]
    specs = [
        (points, [(n, 2)], "points"),
        (desired_points, [(n, 2)], "desired_points"),
        (depths, [(n,)], "depths"),
        (_gain(lam), _SCALAR, "lam"),
    ]
    if desired_depths is not None:
        specs.append((desired_depths, [(n,)], "desired_depths"))
    lead, flat = batch(specs)
    zd = flat[4] if desired_depths is not None else None
    return _core.ibvs_velocity(flat[0], flat[1], flat[2], zd, flat[3], interaction).reshape(lead + (6,))


def saturate(twist: ArrayLike, v_max: float = DEFAULT_V_MAX, w_max: float = DEFAULT_W_MAX) -> np.ndarray:
    """Scales each twist ``(..., 6)`` as a whole so that no |v_i| exceeds ``v_max`` (m/s) and no
    |ω_i| exceeds ``w_max`` (rad/s), keeping its direction (ViSP's camera simulator)."""
    v_max, w_max = positive(v_max, "v_max"), positive(w_max, "w_max")
    lead, (x,) = batch([(twist, [(6,)], "twist")])
    return _core.saturate(x, v_max, w_max).reshape(lead + (6,))


def plane_homography(K: ArrayLike, c2Tc1: ArrayLike, n: ArrayLike, d: ArrayLike) -> np.ndarray:
    """Plane-induced homography ``H = K (R + t nᵀ/d) K⁻¹`` (seed 000 eqs. 4–5) → ``(..., 3, 3)``.

    ``(R, t) = c2Tc1`` ``(..., 4, 4)`` maps camera-1 to camera-2 coordinates; the plane is
    ``nᵀX₁ = d`` in camera-1 coordinates with unit ``n`` ``(..., 3)`` and ``d > 0``. ``H`` maps
    camera-1 pixels to camera-2 pixels (``x₂ ~ H x₁``), as ``cv2.warpPerspective`` expects.
    """
    lead, (k, t, nn, dd) = batch([(K, [(3, 3)], "K"), (c2Tc1, [(4, 4)], "c2Tc1"), (n, [(3,)], "n"), (d, _SCALAR, "d")])
    return _core.plane_homography(k, t, nn, dd).reshape(lead + (3, 3))
