"""The fused network input of both papers, built in one place for training and serving alike.

Channel order ``[I1, I2, A1…, A2…]`` (seed 000 §3.2, seed 001 §3): ``I1`` the desired RGB image,
``I2`` the current one, then the maps of the desired image for every map name in order, then those
of the current image. Numpy only, so that serving an exported policy needs no torch.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

#: Channels of the two RGB images at the front of every fused input.
IMAGE_CHANNELS = 6


def stack_input(desired_rgb: np.ndarray | None, current_rgb: np.ndarray | None,
                desired_maps: Sequence[np.ndarray] = (), current_maps: Sequence[np.ndarray] = ()) -> np.ndarray:
    """The ``C×H×W`` uint8 fused input from H×W×3 images and C×H×W maps (images ``None``: maps alone);
    with a leading batch axis on all of them (``N×H×W×3``, ``N×C×H×W``), the ``N×C×H×W`` inputs."""
    if len(desired_maps) != len(current_maps):
        raise ValueError(f"need as many desired as current maps, got {len(desired_maps)} and {len(current_maps)}")
    images = [] if desired_rgb is None else [np.moveaxis(np.asarray(desired_rgb), -1, -3),
                                            np.moveaxis(np.asarray(current_rgb), -1, -3)]
    return np.ascontiguousarray(np.concatenate([*images, *desired_maps, *current_maps], axis=-3))


def channel_order(map_specs: Sequence[Mapping], use_images: bool = True) -> list[str]:
    """Names of the input channels: ``I1.R … I2.B`` then ``A1.<map>[i]…`` then ``A2.<map>[i]…``
    (``<map>`` the record name of each spec, in the order of ``map_specs``)."""
    names = [f"I{i}.{c}" for i in (1, 2) for c in "RGB"] if use_images else []
    for a in (1, 2):
        for spec in map_specs:
            n = int(spec["channels"])
            names += [f"A{a}.{record_name(spec)}" + (f"[{i}]" if n > 1 else "") for i in range(n)]
    return names


def record_name(record: Mapping) -> str:
    """The map name of a stored or exported map record (records written before names existed
    carry only their kind, which was their name)."""
    return record.get("name", record["kind"])
