"""Training pairs rendered on the fly: fresh pose pairs every epoch instead of a fixed image set.

One scene, or several (pair ``k`` shows scene ``k mod S``, so every mini-batch mixes them all)
for a policy meant to servo on photographs it never saw.

Each pair ``k`` of an epoch has a desired pose ``wTc* = wTc_ref · T(δ*)`` with ``δ*`` from the
dataset's sampler (seed 000 §3) and a current pose ``wTc = wTc* · T(s·δ)``, where ``δ`` is a
fresh draw of the same sampler and ``s`` a scale drawn from ``scales`` (``0`` gives a
zero-displacement pair, small scales the fine-pose set of Bateux et al. 2018, scales > 1 the wide
starts the loop meets). The label is the project's label law (CONVENTIONS.md) from current to
desired, as for stored pairs. Views are rendered by the same Rust renderer as the dataset and the
loop, ``chunk`` pairs per call; maps are computed with the trained map specs, as at serving time.
``states`` adds given ``(desired, current)`` world poses to every epoch — the states a policy
visited in closed loop (DAgger, :mod:`fusionservo.learn.dagger`), labelled by the same law.
Everything is a function of ``(seed, epoch)``: the same seed gives the same pairs. Read the pairs
in order (a shuffled sampler would render a chunk per item): their order is random already; the
next chunk is rendered in a background thread while the current one is used. ``input_size`` resizes
the inputs there, exactly as :class:`~fusionservo.models.FusionNet` would (bilinear, corners not
aligned): the training thread then batches 18 % of the bytes at 96 from 227 (at 227 the batching
copy alone took ≈ 70 ms of a 235 ms step).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
import torch
from torch.utils.data import Dataset as TorchDataset

from .. import geometry as g
from ..maps.stack import stack_input
from ..models.fusion import resize_input
from .sampler import PoseSampler
from .scene import Scene

#: Default displacement scales (×σ of the sampler) of the current pose from the desired one.
DEFAULT_SCALES = (0.0, 0.1, 0.3, 1.0, 1.0, 2.0, 3.0)


def scenes_like(scene: Scene, photographs: Sequence[str] | None) -> list[Scene]:
    """``[scene]``, or each photograph (``builtin:NAME`` or a file) on ``scene``'s camera, plane and
    reference pose: the scenes of a run's ``fresh_scenes``."""
    from .scene import fit_to_size, load_image

    if photographs is None:
        return [scene]
    if not isinstance(scene, Scene):
        raise ValueError(f"fresh_scenes puts photographs on a planar scene's plane; {scene.name} is a mesh scene")
    return [Scene.from_image(spec, fit_to_size(load_image(spec), *scene.size), scene.K, scene.reference_pose,
                             (scene.plane_normal, scene.plane_distance), scene.kmeans) for spec in photographs]


class FreshPairs(TorchDataset):
    """``n`` freshly rendered ``(C×H×W float32 input, (6,) float32 label)`` pairs of one epoch."""

    def __init__(self, scene: Scene | Sequence[Scene], sampler: PoseSampler, n: int, seed: int, epoch: int, lam: float,
                 map_specs: Sequence[Mapping] = (), scales: Sequence[float] = DEFAULT_SCALES, chunk: int = 32,
                 states: tuple[np.ndarray, np.ndarray] | None = None, input_size: int | None = None):
        if n < 1 or chunk < 1:
            raise ValueError(f"n and chunk must be ≥ 1, got n={n}, chunk={chunk}")
        if input_size is not None and (isinstance(input_size, bool) or not isinstance(input_size, (int, np.integer))
                                       or input_size < 1):
            raise ValueError(f"input_size must be an integer ≥ 1 or None, got {input_size!r}")
        scenes = [scene] if hasattr(scene, "render") else list(scene)  # a Scene or MeshScene, or a list
        if not scenes or any(s.size != scenes[0].size for s in scenes):
            raise ValueError(f"scenes must be one or more scenes of one image size, got sizes {[s.size for s in scenes]}")
        scales = np.asarray(scales, float)
        if scales.ndim != 1 or len(scales) == 0 or not np.isfinite(scales).all() or (scales < 0).any():
            raise ValueError(f"scales must be a non-empty list of finite numbers ≥ 0, got {list(scales)}")
        self.scenes, self.map_specs, self.chunk = scenes, list(map_specs), int(chunk)
        self.input_size = None if input_size is None else int(input_size)
        rng = np.random.default_rng([seed, epoch, 3])
        desired = g.pose_to_matrix(sampler.perturbations(n, rng))
        delta = sampler.perturbations(n, rng) * rng.choice(scales, n)[:, None]
        current = desired @ g.pose_to_matrix(delta)
        # Pair k shows scene k mod S: a batch drawn from one scene would give BatchNorm per-scene
        # statistics in training and only their mixture at evaluation.
        self.scene_of = np.arange(n) % len(scenes)
        refs = g.pose_to_matrix(np.stack([s.reference_pose for s in scenes]))[self.scene_of]
        self.desired, self.current = refs @ desired, refs @ current
        if states is not None:
            extra_d, extra_c = (np.asarray(a, float) for a in states)
            if extra_d.ndim != 3 or extra_d.shape[1:] != (4, 4) or extra_c.shape != extra_d.shape:
                raise ValueError(f"states must be two (N, 4, 4) arrays of world poses, got {extra_d.shape} and {extra_c.shape}")
            # The visited states mixed among the fresh pairs, in an order fixed by (seed, epoch).
            order = np.random.default_rng([seed, epoch, 4]).permutation(n + len(extra_d))
            self.desired = np.concatenate([self.desired, extra_d])[order]
            self.current = np.concatenate([self.current, extra_c])[order]
            # A state is a world pose on the shared reference frame: it renders on every scene in turn.
            self.scene_of = np.concatenate([self.scene_of, np.arange(len(extra_d)) % len(scenes)])[order]
        self.labels = g.label_velocity(self.current, self.desired, lam).astype(np.float32)
        self.channels = 6 + 2 * sum(int(s["channels"]) for s in self.map_specs)
        self._cached: tuple[int, torch.Tensor] | None = None
        self._next: tuple[int, Future] | None = None
        self._executor: ThreadPoolExecutor | None = None

    def __len__(self) -> int:
        return len(self.labels)

    def _maps(self, images: np.ndarray) -> list[np.ndarray]:
        from ..maps import MapSpec
        from ..maps.moments import MomentNormalization
        from ..maps.store import finish

        out = []
        for spec in self.map_specs:
            norm = MomentNormalization.from_dict(spec["normalization"]) if spec.get("normalization") else None
            out.append(finish(MapSpec(spec["kind"], spec["params"]).compute(images), norm))
        return out

    def _build(self, c: int) -> torch.Tensor:
        sl = slice(c * self.chunk, min((c + 1) * self.chunk, len(self)))
        m = sl.stop - sl.start
        views = np.empty((2 * m, *self.scenes[0].size, 3), np.uint8)
        for s, scene in enumerate(self.scenes):  # one render call per scene of the chunk
            k = np.flatnonzero(self.scene_of[sl] == s)
            if len(k):
                rendered = scene.render(np.vstack([self.desired[sl][k], self.current[sl][k]]))
                views[k], views[m + k] = rendered[: len(k)], rendered[len(k):]
        maps = self._maps(views)
        x = torch.from_numpy(stack_input(views[:m], views[m:], [a[:m] for a in maps], [a[m:] for a in maps]))
        x = x.float().div_(255.0)  # one conversion per chunk, not per pair
        return x if self.input_size is None else resize_input(x, self.input_size)

    def _chunk(self, c: int) -> torch.Tensor:
        if self._cached is None or self._cached[0] != c:
            if self._next is not None and self._next[0] == c:
                self._cached = (c, self._next[1].result())
            else:
                self._cached = (c, self._build(c))
            # The next chunk renders in a thread (Rust and torch release the GIL) while this one trains.
            nxt = c + 1
            self._next = (nxt, self._pool().submit(self._build, nxt)) if nxt * self.chunk < len(self) else None
        return self._cached[1]

    def _pool(self) -> ThreadPoolExecutor:
        if self._executor is None:
            self._executor = ThreadPoolExecutor(1, thread_name_prefix="fresh-pairs")
        return self._executor

    def __getstate__(self) -> dict:
        # A worker process starts with no prefetch in flight.
        return {**self.__dict__, "_cached": None, "_next": None, "_executor": None}

    def __getitem__(self, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        if not 0 <= k < len(self):
            raise IndexError(f"pair {k} out of range for {len(self)} pairs")
        return self._chunk(k // self.chunk)[k % self.chunk], torch.from_numpy(self.labels[k])
