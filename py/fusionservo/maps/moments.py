"""Angular image-moment maps (seed 001, §2.3, Algorithm 3, equations (1)–(10)).

Coordinates: dense moments of a binary image, ``x`` = column, ``y`` = row, origin at the centre of
the top-left pixel (CONVENTIONS, "Units and frames"), each foreground pixel weighing 1 — the
convention of ``cv2.moments(..., binaryImage=True)``.

Features (``kind``):

- ``"chaumette"``: ``(s_x, s_y, α)`` — eqs. (3)–(5) with CONVENTIONS' sign fix
  ``s_y = (s2·c3 − c2·s3)/K`` (seed 001 prints ``+``; ViSP's ``vpMomentCInvariant::calcSxSy``
  uses ``−``). ``s_x + i·s_y = (c2 + i·s2)·conj(c3 + i·s3)/K`` turns by ``−θ`` when the shape
  turns by ``θ``, so ``s_x² + s_y²`` is rotation invariant; dense moments use ``a = m00``.
- ``"tahri"``: ``(τ, ξ, α)`` — eqs. (8)–(9), ViSP's C9 = I13/I15 and C10 = I14/I15:
  ``I_n1 = |c32|²``, ``I_n2 = |c41|²``, ``I_n3 = |c50|²`` for the complex moments
  ``c_pq = Σ (x + iy)^p (x − iy)^q``, hence invariant to translation, scale and rotation.
- ``α = ½·atan2(2μ11, μ20 − μ02)`` (eq. 5, four-quadrant so that it covers (−π/2, π/2]).

Degenerate regions: an empty region gives ``(0, 0, 0)``; a ratio whose denominator vanishes
relative to its natural size (``I1 ≤ 1e-12·I3²`` for ``K``, ``I_n3 ≤ 1e-12·I3⁵/a³`` for τ, ξ —
e.g. a centred square, a disk, a single pixel, any centrally symmetric shape) gives 0.

Cell maps (Algorithm 3): Otsu binarization, a rows × cols grid whose edges are
``(i·H) // rows`` and ``(j·W) // cols``, optionally each cell grown on every side by 25 % of its own
size (clipped to the image) so that it overlaps its neighbours (step 3). The features of the
(possibly grown) cell are painted on the **non-overlapping** tiling, so each pixel takes the value
of the one cell whose tile holds it. Per-cell moments up to order 5 are two matrix products
``Y_qᵀ · B · X_p`` with power matrices in coordinates centred on each cell, which keeps them free
of cancellation and needs no loop over pixels.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from .._io import rgb_to_grey

#: Highest moment order the features need (eq. 9).
MAX_ORDER = 5
#: Feature kinds and the names of their three maps.
KINDS = {"chaumette": ("s_x", "s_y", "alpha"), "tahri": ("tau", "xi", "alpha")}
#: Which side of the Otsu threshold is the object.
FOREGROUNDS = ("dark", "light")
#: Step 3 of Algorithm 3: each cell overlaps each neighbour by this fraction of its size.
OVERLAP_FRACTION = 0.25
#: Relative size under which a denominator counts as zero.
DEGENERATE_TOLERANCE = 1e-12
#: Version of the :class:`MomentNormalization` dictionary.
NORMALIZATION_FORMAT_VERSION = 1


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise ValueError(f"unknown kind {kind!r}; expected one of {tuple(KINDS)}")


def _check_binary(binary: np.ndarray) -> np.ndarray:
    """H×W bool or integer array (non-zero = foreground) → H×W float64 of 0/1."""
    binary = np.asarray(binary)
    if binary.ndim != 2 or not (binary.dtype == bool or np.issubdtype(binary.dtype, np.integer)):
        raise ValueError(f"binary image must be H×W bool or integer, got shape {binary.shape} dtype {binary.dtype}")
    if binary.size == 0:
        raise ValueError(f"binary image must be non-empty, got shape {binary.shape}")
    return (binary != 0).astype(np.float64)


def _as_grey(image: np.ndarray) -> np.ndarray:
    """H×W×3 uint8 RGB or H×W uint8 grey → H×W uint8 grey."""
    image = np.asarray(image)
    if image.ndim == 3:
        return rgb_to_grey(image)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise ValueError(f"image must be H×W×3 or H×W uint8, got shape {image.shape} dtype {image.dtype}")
    if image.size == 0:
        raise ValueError(f"image must be non-empty, got shape {image.shape}")
    return image


def _power_matrices(length: int, windows: np.ndarray, origins: np.ndarray, order: int) -> np.ndarray:
    """``P[p, i, k] = (i − origins[k])^p`` for ``windows[k, 0] ≤ i < windows[k, 1]``, else 0."""
    index = np.arange(length, dtype=np.float64)[:, None]
    inside = (index >= windows[:, 0]) & (index < windows[:, 1])
    offsets = np.where(inside, index - origins, 0.0)
    # Running products are several times faster than float powers.
    powers = np.cumprod(np.broadcast_to(offsets, (order, *offsets.shape)), axis=0)
    return np.concatenate([inside[None].astype(np.float64), powers])


def _window_moments(
    b: np.ndarray,
    row_windows: np.ndarray,
    col_windows: np.ndarray,
    row_origins: np.ndarray,
    col_origins: np.ndarray,
    order: int = MAX_ORDER,
) -> np.ndarray:
    """Raw moments (eq. 1) of every window ``rows[r] × cols[c]`` of a 0/1 float image about its origin.

    ``M[p, q, r, c] = Σ (x − col_origins[c])^p (y − row_origins[r])^q · b(y, x)`` over the window,
    as ``Y_qᵀ · B · X_p``. Windows are half-open ``[start, stop)`` (K×2 int arrays), may overlap.
    """
    xs = _power_matrices(b.shape[1], col_windows, col_origins, order)
    ys = _power_matrices(b.shape[0], row_windows, row_origins, order)
    return np.einsum("qhr,phc->pqrc", ys, b @ xs, optimize=True)


def _whole_image_moments(b: np.ndarray, origin: tuple[float, float], order: int = MAX_ORDER) -> np.ndarray:
    """Raw moments ``m[p, q]`` of a whole 0/1 float image about ``origin = (row, col)``."""
    rows, cols = np.array([[0, b.shape[0]]]), np.array([[0, b.shape[1]]])
    return _window_moments(b, rows, cols, np.array([origin[0]]), np.array([origin[1]]), order)[..., 0, 0]


def raw_moments(binary: np.ndarray, order: int = MAX_ORDER) -> np.ndarray:
    """Raw moments ``m[p, q] = Σ x^p y^q b(y, x)`` (eq. 1) of a whole binary image → (order+1)² array.

    Pixel coordinates (x = column, y = row, origin at the top-left pixel centre), as ``cv2.moments``.
    """
    return _whole_image_moments(_check_binary(binary), (0.0, 0.0), order)


def _shift_matrix(centroid: np.ndarray, order: int) -> np.ndarray:
    """``T[..., p, i] = C(p, i)·(−g)^(p−i)`` (0 for i > p): moves an axis' origin onto ``g``."""
    powers = np.arange(order + 1)
    binomial = np.array([[math.comb(p, i) for i in powers] for p in powers], dtype=np.float64)
    exponent = np.clip(powers[:, None] - powers[None, :], 0, None)
    return binomial * (-np.asarray(centroid)[..., None, None]) ** exponent


def central_moments(moments: np.ndarray) -> np.ndarray:
    """Centred moments μ_pq (eq. 2) from raw moments ``m[p, q, ...]`` by the binomial formula.

    ``μ_pq = Σ_ij C(p,i) C(q,j) (−x_g)^(p−i) (−y_g)^(q−j) m_ij`` with ``x_g = m10/m00``,
    ``y_g = m01/m00`` relative to the same origin, i.e. ``μ = T_x · m · T_yᵀ`` per region;
    empty regions (m00 = 0) give all zeros.
    """
    order = moments.shape[0] - 1
    m = np.moveaxis(moments, (0, 1), (-2, -1))
    m00 = np.where(m[..., 0, 0] > 0, m[..., 0, 0], 1.0)
    shift_x = _shift_matrix(m[..., 1, 0] / m00, order)
    shift_y = _shift_matrix(m[..., 0, 1] / m00, order)
    return np.moveaxis(shift_x @ m @ np.swapaxes(shift_y, -1, -2), (-2, -1), (0, 1))


def _ratio(numerator: np.ndarray, denominator: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``numerator / denominator`` where ``denominator > tolerance·scale``, else 0 (degenerate)."""
    valid = denominator > DEGENERATE_TOLERANCE * scale
    return np.where(valid, numerator / np.where(valid, denominator, 1.0), 0.0)


def orientation(mu: np.ndarray) -> np.ndarray:
    """α = ½·atan2(2μ11, μ20 − μ02) (eq. 5), radians in (−π/2, π/2]."""
    return 0.5 * np.arctan2(2.0 * mu[1, 1], mu[2, 0] - mu[0, 2])


def chaumette_features(mu: np.ndarray, area: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(s_x, s_y, α)`` from centred moments ``mu[p, q, ...]`` and area ``a`` (eqs. 3–5, sign-fixed)."""
    c1, s1 = mu[2, 0] - mu[0, 2], 2.0 * mu[1, 1]
    c2, s2 = mu[0, 3] - 3.0 * mu[2, 1], mu[3, 0] - 3.0 * mu[1, 2]
    c3, s3 = c1 * c1 - s1 * s1, 2.0 * s1 * c1
    i1, i3 = c1 * c1 + s1 * s1, mu[2, 0] + mu[0, 2]
    # s_x = (c2c3 + s2s3)/K with K = I1·I3^{3/2}/√a; dividing by I1 via _ratio flags K → 0.
    root = np.sqrt(np.where(area > 0, area, 1.0)) / np.where(i3 > 0, i3, 1.0) ** 1.5
    s_x = _ratio((c2 * c3 + s2 * s3) * root, i1, i3 * i3)
    s_y = _ratio((s2 * c3 - c2 * s3) * root, i1, i3 * i3)  # CONVENTIONS: '−', seed 001 eq. 4 prints '+'
    return s_x, s_y, orientation(mu)


def tahri_features(mu: np.ndarray, area: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(τ, ξ, α)`` from centred moments ``mu[p, q, ...]`` (eqs. 8–9; ViSP's C9, C10)."""
    i_n1 = (mu[5, 0] + 2 * mu[3, 2] + mu[1, 4]) ** 2 + (mu[0, 5] + 2 * mu[2, 3] + mu[4, 1]) ** 2
    i_n2 = (mu[5, 0] - 2 * mu[3, 2] - 3 * mu[1, 4]) ** 2 + (mu[0, 5] - 2 * mu[2, 3] - 3 * mu[4, 1]) ** 2
    i_n3 = (mu[5, 0] - 10 * mu[3, 2] + 5 * mu[1, 4]) ** 2 + (mu[0, 5] - 10 * mu[2, 3] + 5 * mu[4, 1]) ** 2
    # (a·r⁵)² with r² = I3/a is the size a squared fifth-order moment has.
    scale = (mu[2, 0] + mu[0, 2]) ** 5 / np.where(area > 0, area, 1.0) ** 3
    return _ratio(i_n1, i_n3, scale), _ratio(i_n2, i_n3, scale), orientation(mu)


def features_from_moments(moments: np.ndarray, kind: str = "chaumette") -> np.ndarray:
    """The three features of ``kind`` from raw moments ``m[p, q, ...]`` → array ``(3, ...)``."""
    _check_kind(kind)
    mu = central_moments(moments)
    compute = chaumette_features if kind == "chaumette" else tahri_features
    return np.stack(compute(mu, moments[0, 0]))


def moment_features(binary: np.ndarray, kind: str = "chaumette") -> tuple[float, float, float]:
    """The three angular features of the whole binary image (dense moments, ``a = m00``).

    ``kind="chaumette"`` → ``(s_x, s_y, α)``; ``kind="tahri"`` → ``(τ, ξ, α)``. ``binary`` is an
    H×W bool/integer array, non-zero = foreground; an empty image gives ``(0.0, 0.0, 0.0)``.
    """
    b = _check_binary(binary)
    # Moments about the image centre keep the powers small before centring.
    moments = _whole_image_moments(b, ((b.shape[0] - 1) / 2.0, (b.shape[1] - 1) / 2.0))
    return tuple(float(v) for v in features_from_moments(moments, kind))


def binarize(grey: np.ndarray, foreground: str = "dark") -> np.ndarray:
    """Algorithm 3, step 1: Otsu binarization of a uint8 grey image → H×W bool object mask.

    ``cv2.threshold(..., THRESH_OTSU)`` gives threshold ``t``; ``"dark"`` objects are ``grey ≤ t``
    (the paper's scenes: dark objects on a light background), ``"light"`` objects ``grey > t``.
    """
    if foreground not in FOREGROUNDS:
        raise ValueError(f"unknown foreground {foreground!r}; expected one of {FOREGROUNDS}")
    mode = cv2.THRESH_BINARY_INV if foreground == "dark" else cv2.THRESH_BINARY
    _, mask = cv2.threshold(grey, 0, 1, mode | cv2.THRESH_OTSU)
    return mask.astype(bool)


def cell_edges(length: int, cells: int) -> np.ndarray:
    """Edges ``(i·length) // cells`` for i = 0..cells of a non-overlapping split of one axis."""
    return (np.arange(cells + 1) * length) // cells


def cell_windows(length: int, cells: int, overlap: bool) -> np.ndarray:
    """Half-open ``[start, stop)`` windows (cells×2) of the cells along one axis.

    With ``overlap`` each cell grows on both sides by ``round(0.25 · its size)``, clipped to the axis
    (Algorithm 3, step 3).
    """
    edges = cell_edges(length, cells)
    windows = np.stack([edges[:-1], edges[1:]], axis=1)
    if overlap:
        margin = np.floor(OVERLAP_FRACTION * (windows[:, 1] - windows[:, 0]) + 0.5).astype(int)
        windows = np.clip(windows + np.stack([-margin, margin], axis=1), 0, length)
    return windows


def _check_grid(grid: tuple[int, int], shape: tuple[int, int]) -> tuple[int, int]:
    is_count = lambda n: isinstance(n, (int, np.integer)) and not isinstance(n, bool) and n >= 1  # noqa: E731
    if not isinstance(grid, (tuple, list)) or len(grid) != 2 or not all(is_count(n) for n in grid):
        raise ValueError(f"grid must be two positive integers (rows, cols), got {grid!r}")
    if grid[0] > shape[0] or grid[1] > shape[1]:
        raise ValueError(f"grid {tuple(grid)} has more cells than the image has pixels ({shape[0]}×{shape[1]})")
    return int(grid[0]), int(grid[1])


def cell_features(
    binary: np.ndarray, *, kind: str = "chaumette", grid: tuple[int, int] = (12, 16), overlap: bool = False
) -> np.ndarray:
    """The three features of ``kind`` for every cell of a binary image → ``(3, rows, cols)``."""
    _check_kind(kind)
    b = _check_binary(binary)
    rows, cols = _check_grid(grid, b.shape)
    row_windows, col_windows = cell_windows(b.shape[0], rows, overlap), cell_windows(b.shape[1], cols, overlap)
    # Origins at window centres keep the fifth powers small (no catastrophic cancellation).
    row_origins, col_origins = (row_windows.sum(axis=1) - 1) / 2.0, (col_windows.sum(axis=1) - 1) / 2.0
    return features_from_moments(_window_moments(b, row_windows, col_windows, row_origins, col_origins), kind)


def paint_cells(values: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``(n, rows, cols)`` cell values → ``(n, H, W)`` maps, each pixel taking its tile's value."""
    rows, cols = values.shape[1:]
    row_cell = np.repeat(np.arange(rows), np.diff(cell_edges(shape[0], rows)))
    col_cell = np.repeat(np.arange(cols), np.diff(cell_edges(shape[1], cols)))
    return values[:, row_cell[:, None], col_cell[None, :]]


def moment_maps(
    rgb_or_gray: np.ndarray,
    *,
    kind: str = "chaumette",
    grid: tuple[int, int] = (12, 16),
    overlap: bool = False,
    foreground: str = "dark",
) -> np.ndarray:
    """Seed 001's angular image-moment maps (Algorithm 3, steps 1–4) → ``(3, H, W)`` float64.

    ``rgb_or_gray`` is H×W×3 uint8 RGB or H×W uint8 grey; ``grid`` is (rows, cols) — the paper's
    192 = 12×16 (60×80 cells at 720×1280) and 960 = 24×40 (30×32 cells); ``overlap`` grows every cell
    by 25 % of its size towards each neighbour. Maps are raw; scale them with
    :class:`MomentNormalization` (eq. 10).
    """
    grey = _as_grey(rgb_or_gray)
    features = cell_features(binarize(grey, foreground), kind=kind, grid=grid, overlap=overlap)
    return paint_cells(features, grey.shape)


@dataclass(frozen=True)
class MomentNormalization:
    """Eq. 10: ``IM_new = (IM_old − min)/(max − min)·255`` with per-map training min and max.

    ``minimum`` and ``maximum`` hold one value per map (three for :func:`moment_maps`). Values
    outside the training range are clipped to 0 / 255; a map whose range is empty maps to 0.
    """

    minimum: tuple[float, ...]
    maximum: tuple[float, ...]

    def __post_init__(self) -> None:
        # Plain float tuples make instances comparable and JSON-ready whatever sequence was given.
        object.__setattr__(self, "minimum", tuple(float(v) for v in self.minimum))
        object.__setattr__(self, "maximum", tuple(float(v) for v in self.maximum))
        if len(self.minimum) != len(self.maximum) or len(self.minimum) == 0:
            lengths = f"{len(self.minimum)} and {len(self.maximum)}"
            raise ValueError(f"minimum and maximum need the same non-zero length, got {lengths}")
        if not all(math.isfinite(v) for v in (*self.minimum, *self.maximum)):
            raise ValueError("minimum and maximum must be finite")
        if any(lo > hi for lo, hi in zip(self.minimum, self.maximum)):
            raise ValueError(f"minimum {self.minimum} exceeds maximum {self.maximum}")

    @classmethod
    def fit(cls, maps_list: Iterable[np.ndarray]) -> MomentNormalization:
        """Per-map min and max over training maps, each ``(n, H, W)`` with the same n (step 5)."""
        lows, highs = [], []
        for maps in maps_list:
            maps = np.asarray(maps, dtype=np.float64)
            if maps.ndim != 3 or maps.size == 0:
                raise ValueError(f"maps must be a non-empty n×H×W array, got shape {maps.shape}")
            lows.append(maps.min(axis=(1, 2)))
            highs.append(maps.max(axis=(1, 2)))
        if not lows:
            raise ValueError("fit needs at least one n×H×W array of maps")
        if len({low.shape for low in lows}) != 1:
            raise ValueError(f"all maps need the same number of channels, got {sorted({low.shape[0] for low in lows})}")
        return cls(tuple(np.min(lows, axis=0).tolist()), tuple(np.max(highs, axis=0).tolist()))

    def apply(self, maps: np.ndarray) -> np.ndarray:
        """Eq. 10 on ``(n, H, W)`` maps → uint8, rounded and clipped to 0..255 (step 6)."""
        maps = np.asarray(maps, dtype=np.float64)
        if maps.ndim != 3 or maps.shape[0] != len(self.minimum):
            raise ValueError(f"maps must be {len(self.minimum)}×H×W, got shape {maps.shape}")
        low = np.asarray(self.minimum)[:, None, None]
        span = np.asarray(self.maximum)[:, None, None] - low
        scaled = np.where(span > 0, (maps - low) / np.where(span > 0, span, 1.0) * 255.0, 0.0)
        return np.clip(np.floor(scaled + 0.5), 0, 255).astype(np.uint8)

    def to_dict(self) -> dict:
        """JSON-ready ``{"format_version", "minimum", "maximum"}``."""
        return {
            "format_version": NORMALIZATION_FORMAT_VERSION,
            "minimum": list(self.minimum),
            "maximum": list(self.maximum),
        }

    @classmethod
    def from_dict(cls, data: dict) -> MomentNormalization:
        """Inverse of :meth:`to_dict`; raises ``ValueError`` on a wrong version or missing key."""
        if not isinstance(data, dict) or data.get("format_version") != NORMALIZATION_FORMAT_VERSION:
            expected = f"a MomentNormalization dict with format_version {NORMALIZATION_FORMAT_VERSION}"
            raise ValueError(f"expected {expected}, got {data!r}")
        try:
            return cls(tuple(data["minimum"]), tuple(data["maximum"]))
        except (KeyError, TypeError) as error:
            raise ValueError(f"bad MomentNormalization dict: {error}") from error
