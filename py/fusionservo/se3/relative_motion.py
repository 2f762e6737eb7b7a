"""The object's motion between consecutive frames, solved pair by pair on seed 002's photometric
and depth-consistency losses (eqs. 5–6), and accumulated from the first frame: Table I's first
row (relative motion accumulated from the initial pose, SfM-Net-like) and the start the network
is trained from with ``init="motion"``.

Why pair by pair: the losses see only ``g_{t+1}·g_t⁻¹``. Descending on every frame's pose at once
(free poses, or the network that outputs them) from one constant pose, an interior frame gets
opposite pushes from its two pairs, so a motion spreads along the chain only by diffusion and
no rotation grows in any budget here (``scripts/se3_free_poses.py``). One pair's motion alone is
a 6-parameter problem whose basin holds the identity, frames being 1/30 s apart. Each motion is
parametrized about the centroid ``c`` of frame t's masked point cloud, ``M = [R(ω) | c + δ − R·c]``,
so a rotation does not also swing the object about the camera.

The losses are evaluated on the mask's pixels only (:func:`masked_pair_losses`, the same
numbers as :func:`.warp.pair_losses` at a fraction of the cost). ``loss="point-cloud"`` solves
each pair on the masked point clouds alone instead (:func:`point_cloud_loss`, no image term):
Table I's second row, the SE3-Pose-Net-like baseline built the same way.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import torch
import torch.nn.functional as F
from scipy.sparse.linalg import spsolve

from .. import geometry as geo
from .lie import inverse, se3_exp, so3_log, twist_of
from .warp import project

#: What :func:`pair_motions` minimizes: seed 002's eqs. 5–6, or the point clouds' Chamfer distance.
PAIR_LOSSES = ("photometric", "point-cloud")
#: Pairs solved together (one Adam problem: the pairs are independent, the batch only amortizes).
CHUNK = 64


#: ``sigma`` (m, rad) of the known end pose's edge in :func:`motion_poses`: far tighter than a pair's.
ENDS_SIGMA = (1e-4, 1e-4)
#: Huber threshold (whitened residual norm) of :func:`motion_poses`' pose graph: the best of none,
#: 0.3, 0.5, 0.7, 1, 2, 3 and 5 on the flip-box (docs/guide/demos.md), flat from 0.3 to 1.
HUBER = 1.0


def _grid(uv: torch.Tensor, h: int, w: int) -> torch.Tensor:
    return torch.stack([2 * uv[..., 0] / (w - 1) - 1, 2 * uv[..., 1] / (h - 1) - 1], -1)[:, None]


def mask_points(depth: torch.Tensor, mask: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Eq. 2 on the mask's pixels with known depth, padded to the largest count:
    ``(B, P, 3)`` camera-frame points, ``(B, P, 2)`` their pixels ``(u, v)`` and ``(B, P)`` which are real."""
    known = mask & torch.isfinite(depth)
    count = known.flatten(1).sum(1)
    P = max(int(count.max()), 1)
    w = depth.shape[-1]
    order = torch.argsort((~known).flatten(1).to(torch.uint8), dim=1, stable=True)[:, :P]  # real pixels first
    valid = torch.arange(P)[None] < count[:, None]
    u, v = (order % w).to(depth.dtype), (order // w).to(depth.dtype)
    d = torch.where(valid, torch.gather(torch.nan_to_num(depth).flatten(1), 1, order), torch.zeros_like(u))
    Kinv = torch.linalg.inv(K.to(depth.dtype))
    rays = torch.stack([u, v, torch.ones_like(u)], -1) @ Kinv.T
    return d[..., None] * rays, torch.stack([u, v], -1), valid


def masked_warp_losses(points: torch.Tensor, pixels: torch.Tensor, valid: torch.Tensor, rgb_t: torch.Tensor,
                       rgb_t1: torch.Tensor, depth_t1: torch.Tensor, M: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Eqs. 5–6 forward, like :func:`.warp.warp_losses`, on frame t's masked points (from
    :func:`mask_points`) moved by ``M = g_{t+1}·g_t⁻¹`` ``(B, 4, 4)``; images ``(B, 3, H, W)``,
    ``depth_t1`` ``(B, H, W)`` (NaN unknown)."""
    h, w = depth_t1.shape[-2:]
    X1 = torch.einsum("bij,bpj->bpi", M[:, :3, :3], points) + M[:, None, :3, 3]
    uv, z1 = project(X1, K)
    grid = _grid(uv, h, w).to(rgb_t1.dtype)
    at = lambda image: F.grid_sample(image, grid, mode="bilinear", padding_mode="zeros", align_corners=True)[:, :, 0]  # noqa: E731
    known_t1 = torch.isfinite(depth_t1)
    d_t1 = torch.where(known_t1, depth_t1, torch.zeros_like(depth_t1))
    trusted = at(known_t1[:, None].to(d_t1.dtype))[:, 0] > 1 - 1e-6
    ok = valid & trusted & (z1 > 0)
    n = ok.sum().clamp(min=1)
    own = F.grid_sample(rgb_t, _grid(pixels, h, w).to(rgb_t.dtype), mode="nearest", align_corners=True)[:, :, 0]
    photo = (own - at(rgb_t1)).abs().sum(1)
    consis = (z1 - at(d_t1[:, None])[:, 0]).abs()
    return torch.where(ok, photo, 0).sum() / n, torch.where(ok, consis, 0).sum() / n


def masked_pair_losses(rgb: tuple, depth: tuple, mask: tuple, M: torch.Tensor, K: torch.Tensor,
                       points: tuple | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward plus backward photometric and depth losses of pairs ``(t, t+1)`` moved by
    ``M = g_{t+1}·g_t⁻¹``: :func:`.warp.pair_losses` with ``g_t = I``, ``g_{t+1} = M``, on the
    masks' pixels; ``points``: both frames' :func:`mask_points`, when already at hand."""
    fw, bw = points or tuple(mask_points(depth[i], mask[i], K) for i in (0, 1))
    forward = masked_warp_losses(*fw, rgb[0], rgb[1], depth[1], M, K)
    backward = masked_warp_losses(*bw, rgb[1], rgb[0], depth[0], inverse(M), K)
    return forward[0] + backward[0], forward[1] + backward[1]


def point_cloud_loss(points: tuple, M: torch.Tensor) -> torch.Tensor:
    """Symmetric Chamfer distance (metres, mean over pairs) between frame t's masked point cloud
    moved by ``M = g_{t+1}·g_t⁻¹`` ``(B, 4, 4)`` and frame t+1's: each point's distance to the
    nearest point of the other cloud, averaged both ways. ``points``: both frames'
    :func:`mask_points`. Without the images it cannot see a turn that leaves the cloud's shape
    unchanged (seed 002 §VII.C on its point-cloud baseline)."""
    (X0, _, v0), (X1, _, v1) = points
    Y = torch.einsum("bij,bpj->bpi", M[:, :3, :3], X0) + M[:, None, :3, 3]
    with torch.no_grad():  # the nearest points only; the distances to them carry the gradient, as the min's would
        D = torch.cdist(Y, X1).masked_fill_(~(v0[:, :, None] & v1[:, None, :]), torch.inf)
        to1, to0 = D.argmin(2), D.argmin(1)
    pick = lambda X, i: torch.gather(X, 1, i[..., None].expand(-1, -1, 3))  # noqa: E731
    near = lambda d, v: torch.where(v, d, 0).sum(1) / v.sum(1).clamp(min=1)  # noqa: E731
    fw = near(torch.linalg.vector_norm(Y - pick(X1, to1), dim=-1), v0)
    bw = near(torch.linalg.vector_norm(X1 - pick(Y, to0), dim=-1), v1)
    return (fw + bw).mean()


def _centred_motion(p: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """``[R(ω) | c + δ − R·c]`` of parameters ``p = (δ, ω)`` ``(B, 6)`` about centres ``c`` ``(B, 3)``."""
    M = se3_exp(twist_of(c + p[:, :3], p[:, 3:]))
    top = torch.cat([M[:, :3, :3], (M[:, :3, 3] - (M[:, :3, :3] @ c[..., None])[..., 0])[..., None]], -1)
    return torch.cat([top, M[:, 3:]], -2)


def pair_motions(rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray, K: np.ndarray, gap: int = 1, init: np.ndarray | None = None,
                 steps: int = 300, lr: float = 2e-3, consis_weight: float = 30.0, loss: str = "photometric") -> np.ndarray:
    """``(N−gap, 4, 4)`` motions ``g_{t+gap}·g_t⁻¹`` (camera frame) of one demonstration's frames:
    ``rgb`` ``(N, H, W, 3)`` uint8, ``depth`` ``(N, H, W)`` metres (NaN unknown), ``mask``
    ``(N, H, W)`` bool; each minimizes photometric + ``consis_weight``·depth loss with Adam from
    ``init`` ``(N−gap, 4, 4)`` (default: the identity). A pair where either frame has no masked
    depth keeps its start. The default weight is the best of 0, 1, 10, 30, 100 and 300 on the
    flipping box's consecutive pairs at 64×144 (mean rotation error 0.0097 rad against the
    true 0.032; 0.0102 at the objective's 10, 0.0128 at 0). ``loss="point-cloud"``: the
    :func:`point_cloud_loss` of the masked clouds instead, no image term."""
    if loss not in PAIR_LOSSES:
        raise ValueError(f"loss must be one of {PAIR_LOSSES}, got {loss!r}")
    if steps < 1 or lr <= 0 or gap < 1:
        raise ValueError(f"steps and gap must be ≥ 1 and lr > 0, got {steps}, {gap} and {lr}")
    n = len(rgb)
    if n <= gap or depth.shape != rgb.shape[:3] or mask.shape != rgb.shape[:3]:
        raise ValueError(f"need more than gap = {gap} frames with rgb (N, H, W, 3), depth and mask (N, H, W); got {rgb.shape}, "
                         f"{depth.shape}, {mask.shape}")
    out = np.tile(np.eye(4), (n - gap, 1, 1)) if init is None else np.array(init, dtype=float)
    if out.shape != (n - gap, 4, 4):
        raise ValueError(f"init must be (N−gap, 4, 4) = {(n - gap, 4, 4)}, got {out.shape}")
    Kt = torch.as_tensor(K, dtype=torch.float32)
    seen = (mask & np.isfinite(depth)).any((1, 2))
    todo = np.flatnonzero(seen[:-gap] & seen[gap:])
    for a in range(0, len(todo), CHUNK):
        t = todo[a : a + CHUNK]
        im = [torch.tensor(rgb[s]).permute(0, 3, 1, 2).float() / 255 for s in (t, t + gap)]
        dp = [torch.tensor(depth[s]).float() for s in (t, t + gap)]
        mk = [torch.tensor(mask[s]) for s in (t, t + gap)]
        points = tuple(mask_points(dp[i], mk[i], Kt) for i in (0, 1))
        X, _, valid = points[0]
        centre = (X * valid[..., None]).sum(1) / valid.sum(1, keepdim=True)
        p = _centred_parameters(torch.tensor(out[t], dtype=torch.float32), centre).requires_grad_(True)
        opt = torch.optim.Adam([p], lr)
        for _ in range(steps):
            M = _centred_motion(p, centre)
            if loss == "photometric":
                photo, consis = masked_pair_losses(im, dp, mk, M, Kt, points)
                value = photo + consis_weight * consis
            else:
                value = point_cloud_loss(points, M)
            opt.zero_grad()
            # Sum over pairs, not mean: each pair's Adam step must not depend on how many share the chunk.
            (value * len(t)).backward()
            opt.step()
        with torch.no_grad():
            out[t] = _centred_motion(p, centre).double().numpy()
    return out


def _centred_parameters(M: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """The inverse of :func:`_centred_motion`: ``(δ, ω)`` of motions ``M`` about centres ``c``."""
    R = M[:, :3, :3]
    return torch.cat([M[:, :3, 3] + (R @ c[..., None])[..., 0] - c, so3_log(R)], -1)


def accumulated_poses(motions: np.ndarray, first: np.ndarray) -> np.ndarray:
    """``(N, 4, 4)`` poses ``g_{t+1} = M_t·g_t`` from ``first`` = ``g_0``, each rotation
    re-orthonormalized (SVD) so that rounding does not build up over hundreds of products."""
    poses = [np.asarray(first, dtype=float)]
    for m in motions:
        nxt = m @ poses[-1]
        u, _, vt = np.linalg.svd(nxt[:3, :3])
        nxt[:3, :3] = u @ vt
        poses.append(nxt)
    return np.stack(poses)


def _centroids(depth: np.ndarray, mask: np.ndarray, K: np.ndarray) -> list[np.ndarray | None]:
    """Per frame, the ``(1, 3)`` centroid of the masked point cloud (None where nothing is seen)."""
    Kinv = np.linalg.inv(K)
    out: list[np.ndarray | None] = []
    for d, m in zip(depth, mask):
        v, u = np.nonzero(m & np.isfinite(d))
        out.append((d[v, u, None] * (np.stack([u, v, np.ones_like(u)], 1) @ Kinv.T)).mean(0, keepdims=True) if len(v) else None)
    return out


def centred_origin(poses: np.ndarray, depth: np.ndarray, mask: np.ndarray, K: np.ndarray) -> np.ndarray:
    """The point ``p`` of the object frame (3,) closest, over the frames, to where each frame's
    masked point cloud has its centroid: ``argmin Σ‖g_t·p − c_t‖²`` = mean of ``R_tᵀ(c_t − t_t)``.
    Each view sees one side, so the centroids circle the object's centre as it turns."""
    rows = [T[:3, :3].T @ (c[0] - T[:3, 3]) for T, c in zip(poses, _centroids(depth, mask, K)) if c is not None]
    if not rows:
        raise ValueError("no frame has mask pixels with known depth: the object is never seen")
    return np.mean(rows, 0)


def _adjoint(T: np.ndarray) -> np.ndarray:
    """``(..., 6, 6)`` adjoints of ``(..., 4, 4)`` transforms for twists ``(v, ω)``: ``[[R, [t]×R], [0, R]]``."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    tx = np.zeros(R.shape)
    tx[..., 0, 1], tx[..., 0, 2], tx[..., 1, 2] = -t[..., 2], t[..., 1], -t[..., 0]
    tx -= np.swapaxes(tx, -1, -2)
    out = np.zeros(T.shape[:-2] + (6, 6))
    out[..., :3, :3], out[..., :3, 3:], out[..., 3:, 3:] = R, tx @ R, R
    return out


def pose_graph(poses: np.ndarray, edges: list[tuple[int, np.ndarray]], centre: np.ndarray, sigma: tuple[float, float] = (0.003, 0.01),
               iterations: int = 20, huber: float | None = None) -> np.ndarray:
    """Poses ``(N, 4, 4)`` that best agree with measured motions: ``edges`` holds ``(gap, M)``
    with ``M[t] ≈ g_{t+gap}·g_t⁻¹`` (or ``(gap, M, sigma)`` with that edge's own ``sigma``);
    minimizes ``Σ‖log(M⁻¹·g_{t+gap}·g_t⁻¹)‖²`` (translation over ``sigma[0]`` metres, rotation
    over ``sigma[1]`` radians) by Gauss–Newton over left
    perturbations ``g ← exp(δ)·g``, the first pose held: with ``E = M⁻¹·g_j·g_i⁻¹`` near ``I``,
    ``log E`` moves by ``Ad(M⁻¹)·δ_j − δ_i``. Expressed about ``centre`` (camera frame) so that a
    residual rotation is one about the object, not the camera. Long gaps carry about the same
    error as short ones but over fewer links: they stop the drift of the accumulated chain.
    ``huber``: an edge whose whitened residual norm passes this many sigmas is down-weighted
    (iteratively reweighted least squares with Huber's weight ``min(1, huber/‖r‖)``), so that one
    failed pair is outvoted by the edges that span it instead of being spread over the chain."""
    n = len(poses)
    shift = np.eye(4)
    shift[:3, 3] = -np.asarray(centre, dtype=float)
    P = shift @ poses
    weight = lambda s: np.array([1 / s[0]] * 3 + [1 / s[1]] * 3)  # noqa: E731
    meas = [(np.arange(n - k), np.arange(k, n), np.linalg.inv(shift @ M @ np.linalg.inv(shift)), weight(rest[0] if rest else sigma))
            for k, M, *rest in edges]
    for _ in range(iterations):
        rows, cols, vals, res = [], [], [], []
        r0 = 0
        for i, j, Minv, w in meas:
            r = geo.se3_log(Minv @ P[j] @ np.linalg.inv(P[i])) * w
            norm = np.linalg.norm(r, axis=1, keepdims=True)
            root = np.ones_like(norm) if huber is None else np.sqrt(np.minimum(1.0, huber / np.maximum(norm, 1e-300)))
            r = r * root
            res.append(r.ravel())
            e = r0 + 6 * np.arange(len(i))[:, None, None] + np.arange(6)[None, :, None]  # (E, 6, 1) row indices
            for node, block in ((j, _adjoint(Minv)), (i, -np.broadcast_to(np.eye(6), (len(i), 6, 6)))):
                c = 6 * (node - 1)[:, None, None] + np.arange(6)[None, None, :]
                keep = np.broadcast_to((node > 0)[:, None, None], (len(i), 6, 6))
                rows.append(np.broadcast_to(e, (len(i), 6, 6))[keep])
                cols.append(np.broadcast_to(c, (len(i), 6, 6))[keep])
                vals.append((root[:, :, None] * w[None, :, None] * block)[keep])
            r0 += 6 * len(i)
        J = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(r0, 6 * (n - 1)))
        step = -spsolve((J.T @ J).tocsc(), J.T @ np.concatenate(res))
        P[1:] = geo.se3_exp(step.reshape(n - 1, 6)) @ P[1:]
        u, _, vt = np.linalg.svd(P[1:, :3, :3])
        P[1:, :3, :3] = u @ vt
        if np.abs(step).max() < 1e-10:
            break
    return np.linalg.inv(shift) @ P


def motion_edges(rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray, K: np.ndarray, gaps: tuple[int, ...] = (1, 2, 4, 8),
                 refine_steps: int = 100, **solver) -> list[tuple[int, np.ndarray]]:
    """The pose graph's edges ``(gap, M)`` of one demonstration: its consecutive pair motions, then
    the motions across each of ``gaps`` frames solved from their accumulation. ``solver``:
    :func:`pair_motions`'s ``steps``, ``lr`` and ``consis_weight`` (the longer gaps take
    ``refine_steps`` instead of ``steps``: they start close) and ``loss``."""
    if not gaps or gaps[0] != 1 or any(b <= a for a, b in zip(gaps, gaps[1:])):
        raise ValueError(f"gaps must rise from 1, got {gaps}")
    edges = [(1, pair_motions(rgb, depth, mask, K, **solver))]
    poses = accumulated_poses(edges[0][1], np.eye(4))
    for k in (k for k in gaps[1:] if k < len(rgb)):
        start = poses[k:] @ np.linalg.inv(poses[:-k])
        edges.append((k, pair_motions(rgb, depth, mask, K, gap=k, init=start, **{**solver, "steps": refine_steps})))
    return edges


def poses_from_edges(edges: list[tuple[int, np.ndarray]], depth: np.ndarray, mask: np.ndarray, K: np.ndarray, g_wc: np.ndarray,
                     ends: tuple[np.ndarray, np.ndarray] | None = None, huber: float | None = HUBER) -> np.ndarray:
    """``(N, 4, 4)`` poses ``cTo`` from :func:`motion_edges`: the consecutive motions accumulated,
    then every edge reconciled (:func:`pose_graph`). The losses fix the object frame only up to a
    constant change; this one has the world's axes at the first frame (``R = R_cw``: the
    demonstrations' convention, an object that starts upright) and its origin at
    :func:`centred_origin`. ``ends``: the first and last frames' poses ``cTo``, known (seed 002's
    semi-supervised setting, §IV.B: the object's start and end poses from landmarks): the chain
    starts at the first, the pose graph holds the last as one more edge (across the whole video,
    ``ENDS_SIGMA``), and the object frame is theirs. ``huber``: :func:`pose_graph`'s robust
    weighting (``None``: plain least squares)."""
    if ends is None:
        first = np.eye(4)
        first[:3, :3] = np.asarray(g_wc, dtype=float)[:3, :3].T
    else:
        first = np.asarray(ends[0], dtype=float)
    poses = accumulated_poses(edges[0][1], first)
    edges = list(edges)
    if ends is not None:
        edges.append((len(poses) - 1, (np.asarray(ends[1], dtype=float) @ np.linalg.inv(first))[None], ENDS_SIGMA))
    if len(edges) > 1:
        X = np.concatenate([c for c in _centroids(depth, mask, K) if c is not None] or [np.zeros((1, 3))])
        poses = pose_graph(poses, edges, X.mean(0), huber=huber)
    if ends is not None:
        return poses
    shift = np.eye(4)
    shift[:3, 3] = centred_origin(poses, depth, mask, K)
    return poses @ shift


def motion_poses(rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray, K: np.ndarray, g_wc: np.ndarray, gaps: tuple[int, ...] = (1, 2, 4, 8),
                 refine_steps: int = 100, ends: tuple[np.ndarray, np.ndarray] | None = None, huber: float | None = HUBER,
                 **solver) -> np.ndarray:
    """``(N, 4, 4)`` poses ``cTo`` of one demonstration from its pair motions:
    :func:`poses_from_edges` of :func:`motion_edges` (their arguments)."""
    return poses_from_edges(motion_edges(rgb, depth, mask, K, gaps, refine_steps, **solver), depth, mask, K, g_wc, ends, huber)
