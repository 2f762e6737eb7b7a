"""A depth map as a triangle mesh (issue 13): the grid of every ``step``-th pixel back-projected
(``X = Z·K⁻¹(u, v, 1)``), its cells dropped across depth jumps, and its flat regions merged into
larger cells.

Merging is a quadtree over the grid: a block of 2×2 cells (then 4×4, … up to
``2^MAX_LEVEL``) becomes one cell of two triangles where all its cells are meshed and the inverse
depth ``1/Z`` of every grid vertex in it lies within ``flat_tolerance`` (relative) of the two
triangles through its corners (``1/Z`` is affine in the pixel coordinates over a plane, so the
test holds for planes at any slant), and the texture stays within :data:`MAX_TEXEL_SHIFT`
pixels of the capture's: a triangle's texture coordinates (its vertices' pixels) are
interpolated affinely over it in 3-D, where the capture's projection of its points is not; the
two differ by at most ``ΔZ/Z · s / 4`` for a relative depth range ``ΔZ/Z`` across a cell ``s``
pixels wide. Where a merged cell meets finer ones, the finer cells' vertices on its edges
(T-junctions) move along their rays onto the edge (``1/Z`` linear along it), so the mesh has no
cracks; each moves by at most ``flat_tolerance``.
"""

from __future__ import annotations

import numpy as np

#: Largest merged cell: 2^MAX_LEVEL grid cells on a side.
MAX_LEVEL = 4
#: Largest texture shift a merged cell may add, capture pixels.
MAX_TEXEL_SHIFT = 0.1


def grid_mesh(depth: np.ndarray, K: np.ndarray, step: int, max_jump: float,
              flat_tolerance: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(positions N×3, texcoords N×2, triangles M×3 uint32)`` of a depth map's grid (every
    ``step``-th pixel, the last row and column included), camera frame; a cell's two triangles
    are kept where their three depths are known and within ``1 + max_jump`` of each other.
    ``flat_tolerance`` > 0 merges flat regions (module docstring); 0 keeps every cell."""
    if isinstance(flat_tolerance, bool) or not isinstance(flat_tolerance, (int, float, np.integer, np.floating)) \
            or not flat_tolerance >= 0:
        raise ValueError(f"flat_tolerance must be a number ≥ 0 (relative inverse depth), got {flat_tolerance!r}")
    h, w = depth.shape
    us, vs = _grid(w, step), _grid(h, step)
    uu, vv = np.meshgrid(us, vs)
    z = depth[np.ix_(vs, us)]
    ids = np.arange(z.size).reshape(z.shape)
    # A cell's corners: top-left, top-right, bottom-left, bottom-right; its triangles abc, bdc.
    a, b, c, d = ids[:-1, :-1], ids[:-1, 1:], ids[1:, :-1], ids[1:, 1:]
    zf = z.reshape(-1)
    with np.errstate(invalid="ignore"):
        keep = [_meshed(zf[p], zf[q], zf[r], max_jump) for p, q, r in ((a, b, c), (b, d, c))]
    merged = np.zeros(a.shape, bool)
    quads = np.zeros((0, 4), np.int64)
    if flat_tolerance > 0 and min(len(vs), len(us)) >= 2:
        # Cells whose spacing is `step` (the last row and column of cells may be narrower).
        regular = (len(vs) - 1 - int(vs[-1] - vs[-2] != step), len(us) - 1 - int(us[-1] - us[-2] != step))
        quads, merged, z = _merge_flat_cells(z, keep[0] & keep[1], regular, step, flat_tolerance)
    tris = [np.stack([p[m] for p in corners], -1)
            for corners, m in (((a, b, c), keep[0] & ~merged), ((b, d, c), keep[1] & ~merged))]
    tris = np.concatenate(tris + [quads[:, [0, 1, 2]], quads[:, [1, 3, 2]]])
    if len(tris) == 0:
        raise ValueError("the depth map gives no triangle: every grid cell has unknown depth or a jump above max_jump")
    rays = np.stack([uu, vv, np.ones_like(uu)], -1).astype(np.float64) @ np.linalg.inv(K).T
    points = rays * z[..., None]
    # Only vertices some triangle uses: unknown depths never reach the renderer.
    used, inverse = np.unique(tris, return_inverse=True)
    texcoords = np.stack([uu.reshape(-1), vv.reshape(-1)], -1).astype(np.float64)
    return (np.ascontiguousarray(points.reshape(-1, 3)[used]), np.ascontiguousarray(texcoords[used]),
            inverse.reshape(-1, 3).astype(np.uint32))


def _grid(n: int, step: int) -> np.ndarray:
    return np.unique(np.r_[np.arange(0, n, step), n - 1])


def _meshed(z0: np.ndarray, z1: np.ndarray, z2: np.ndarray, max_jump: float) -> np.ndarray:
    """Whether triangles with these vertex depths are kept: all known and positive, no jump."""
    lo, hi = np.minimum(np.minimum(z0, z1), z2), np.maximum(np.maximum(z0, z1), z2)
    return np.isfinite(lo) & np.isfinite(hi) & (lo > 0) & (hi <= lo * (1 + max_jump))


def _merge_flat_cells(z: np.ndarray, full: np.ndarray, regular: tuple[int, int], step: int,
                      tolerance: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The quadtree merge of the module docstring over grid depths ``z`` (rows × columns of
    vertices), whose cells ``full`` keep both triangles and whose first ``regular`` rows and
    columns of cells have the spacing ``step``. Returns the merged cells' corner vertex ids
    (K×4), the base cells they cover, and the depths with the T-junction vertices moved."""
    inv = 1.0 / z
    merge = [full]  # merge[L][i, j]: the 2^L-cell block at (i·2^L, j·2^L) is flat
    for level in range(1, MAX_LEVEL + 1):
        n = 2**level
        rows, cols = regular[0] // n, regular[1] // n
        if rows == 0 or cols == 0:
            break
        kids = merge[-1][: 2 * rows, : 2 * cols].reshape(rows, 2, cols, 2).all((1, 3))
        block = np.lib.stride_tricks.sliding_window_view(inv, (n + 1, n + 1))[::n, ::n][:rows, :cols]
        x, y = np.linspace(0, 1, n + 1)[None, :], np.linspace(0, 1, n + 1)[:, None]
        wa, wb, wc, wd = (block[..., i, j, None, None] for i, j in ((0, 0), (0, -1), (-1, 0), (-1, -1)))
        plane = np.where(x + y <= 1, wa + (wb - wa) * x + (wc - wa) * y, wd + (wc - wd) * (1 - x) + (wb - wd) * (1 - y))
        lo, hi = block.min((-2, -1)), block.max((-2, -1))
        with np.errstate(invalid="ignore"):
            flat = (np.abs(block - plane) <= tolerance * block).all((-2, -1))
            flat &= (hi - lo) / lo * (n * step) / 4 <= MAX_TEXEL_SHIFT
        merge.append(kids & flat)
    # Coarsest first: a flat block inside an emitted one is not emitted.
    shape = full.shape
    covered = np.zeros(shape, bool)
    emitted = []
    for level in range(len(merge) - 1, 0, -1):
        n = 2**level
        m = merge[level] & ~covered[: merge[level].shape[0] * n : n, : merge[level].shape[1] * n : n]
        i, j = np.nonzero(m)
        emitted.append((n, i * n, j * n))
        cover = np.zeros(shape, bool)
        cover[: m.shape[0] * n, : m.shape[1] * n] = np.kron(m, np.ones((n, n), bool))
        covered |= cover
    # Vertices some triangle will use: corners of emitted blocks and of the base cells left.
    active = np.zeros(z.shape, bool)
    for n, r, q in emitted:
        for dr, dq in ((0, 0), (0, n), (n, 0), (n, n)):
            active[r + dr, q + dq] = True
    left = ~covered
    active[:-1, :-1] |= left
    active[:-1, 1:] |= left
    active[1:, :-1] |= left
    active[1:, 1:] |= left
    # T-junctions, largest blocks first: their corners are never inside a smaller block's edge.
    z = z.copy()
    ids = np.arange(z.size).reshape(z.shape)
    quads = []
    for n, r, q in emitted:
        k = np.arange(1, n)
        for r0, q0, dr, dq in ((r, q, 0, 1), (r + n, q, 0, 1), (r, q, 1, 0), (r, q + n, 1, 0)):
            w0, w1 = 1.0 / z[r0, q0], 1.0 / z[r0 + dr * n, q0 + dq * n]
            pr, pq = r0[:, None] + dr * k, q0[:, None] + dq * k
            on = active[pr, pq]
            z[pr[on], pq[on]] = 1.0 / (w0[:, None] + (w1 - w0)[:, None] * k / n)[on]
        quads.append(np.stack([ids[r, q], ids[r, q + n], ids[r + n, q], ids[r + n, q + n]], -1))
    return np.concatenate(quads) if quads else np.zeros((0, 4), np.int64), covered, z
