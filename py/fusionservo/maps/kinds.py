"""The map kinds of seeds 000 and 001, by name, each turning RGB images into uint8 map channels.

========================  ========  ==============================================
kind                      channels  what
========================  ========  ==============================================
``surf``                  1         SURF point map (seed 000 Alg. 1), our Fast-Hessian
``brisk``/``orb``/        1         point maps of OpenCV's detectors (seed 001 Alg. 2)
``sift``/``akaze``
``seg``                   1         regions labelled with their mean grey (seed 001 Alg. 1)
``seg-binary``            1         the same regions, 255
``seg-dilate``/``-erode`` 1         region map disturbed by a square of ``disturb_px`` (Table 4)
``moments-chaumette``     3         cell maps of (s_x, s_y, α) (seed 001 Alg. 3)
``moments-tahri``         3         cell maps of (τ, ξ, α)
========================  ========  ==============================================

Moment maps are real-valued: they are scaled to 0–255 by a per-map min/max fitted on the
training images (seed 001 eq. 10) and stored with the maps, for reuse at inference.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field

import numpy as np

from .points import DETECTORS, point_maps, surf_keypoints

SEG_VARIANTS = {"seg": "region", "seg-binary": "binary", "seg-dilate": "dilate", "seg-erode": "erode"}
MOMENT_KINDS = {"moments-chaumette": "chaumette", "moments-tahri": "tahri"}
KINDS = (*DETECTORS, *SEG_VARIANTS, *MOMENT_KINDS)


@dataclass(frozen=True)
class MapSpec:
    """A map kind and its parameters (``None`` = the documented default for the image size)."""

    kind: str
    params: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown map kind {self.kind!r}; choose one of {', '.join(KINDS)}")
        allowed = _PARAMS[_family(self.kind)]
        unknown = sorted(set(self.params) - set(allowed))
        if unknown:
            raise ValueError(f"map kind {self.kind!r} takes parameters {sorted(allowed)}, got unknown {unknown}")

    @property
    def channels(self) -> int:
        """Map channels per image: 3 for moment kinds, else 1."""
        return 3 if self.kind in MOMENT_KINDS else 1

    @property
    def is_real_valued(self) -> bool:
        """Whether raw maps need the train-split min/max normalization (moment kinds)."""
        return self.kind in MOMENT_KINDS

    def compute(self, images: np.ndarray) -> np.ndarray:
        """Maps ``(N, C, H, W)`` of RGB images ``(N, H, W, 3)``: uint8, or float64 for moment kinds."""
        from .moments import moment_maps
        from .segmentation import segmentation_map

        family = _family(self.kind)
        p = {k: v for k, v in self.params.items() if v is not None}
        if family == "points":
            return point_maps(images, self.kind, **p)[:, None]
        if family == "seg":
            return np.stack([segmentation_map(im, variant=SEG_VARIANTS[self.kind], **p) for im in images])[:, None]
        grid = tuple(p.pop("grid", (12, 16)))
        return np.stack([moment_maps(im, kind=MOMENT_KINDS[self.kind], grid=grid, **p) for im in images])

    def canonical(self) -> "MapSpec":
        """The same maps with every size-independent default written out (``None`` values dropped),
        so specs that compute the same maps compare equal however their parameters were given."""
        given = {k: list(v) if isinstance(v, tuple) else v for k, v in self.params.items() if v is not None}
        return MapSpec(self.kind, {**_fixed_defaults(self.kind), **given})

    def to_dict(self) -> dict:
        """JSON-able record of the kind and its parameters."""
        return {"kind": self.kind, "params": {k: list(v) if isinstance(v, tuple) else v for k, v in self.params.items()}}


def _family(kind: str) -> str:
    return "points" if kind in DETECTORS else "seg" if kind in SEG_VARIANTS else "moments"


def _fixed_defaults(kind: str) -> dict:
    """The defaults of ``kind``'s parameters that do not depend on the image size, read from the
    functions that apply them (the kernel and segmentation radii scale with the size: left out)."""
    from .moments import moment_maps
    from .segmentation import segmentation_map

    if kind in MOMENT_KINDS:
        fn, keys = moment_maps, ("grid", "overlap", "foreground")
    elif kind in ("seg-dilate", "seg-erode"):
        fn, keys = segmentation_map, ("disturb_px",)
    elif kind == "surf":
        fn, keys = surf_keypoints, ("hessian_threshold", "n_octaves", "n_octave_layers")
    else:
        return {}
    defaults = inspect.signature(fn).parameters
    return {k: list(defaults[k].default) if isinstance(defaults[k].default, tuple) else defaults[k].default for k in keys}


_PARAMS = {
    "points": ("f_s", "f_sd", "hessian_threshold", "n_octaves", "n_octave_layers"),
    "seg": ("disturb_px", "s_o", "s_c", "s_e"),
    "moments": ("grid", "overlap", "foreground"),
}
