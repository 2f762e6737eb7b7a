"""Coarse-to-fine servoing: a learned policy brings the camera near the goal, a classical stage finishes.

The learned policy (``coarse``) has a wide basin but a coarse final accuracy; photometric visual
servoing (``fine``, :class:`~fusionservo.loop.photometric.PhotometricServo`) is accurate to a
fraction of a millimetre but only from small offsets. The hand-over is decided from the images
alone, by the fine stage's photometric cost, with hysteresis so that the stage does not chatter.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

Controller = Callable[[np.ndarray, np.ndarray], np.ndarray]

#: Default hand-over thresholds on the relative photometric cost (the cost over the desired
#: image's 2·var(I*)), measured on the 227×227 coffee and astronaut scenes (see CoarseToFine).
TAU_IN = 0.20
TAU_OUT = 0.40
#: Default rise of the relative cost above its lowest value in the coarse stage at which the
#: coarse stage is judged to drive the camera away and is dropped for the episode (see CoarseToFine).
GIVE_UP = 0.15


class CoarseToFine:
    """The loop's callable ``(current_rgb, desired_rgb) → (6,)`` twist, switching between two stages.

    Switch rule, evaluated at every call before a command is produced, with
    ``c = cost(current, desired)`` (default: the relative photometric cost
    ``fine.cost(current, desired) / fine.contrast(desired)``, so that one pair of thresholds holds
    on scenes of any contrast):

    - the stage starts as ``"coarse"`` (and again after :meth:`reset`);
    - in ``"coarse"``: if ``c < tau_in`` the stage becomes ``"fine"``;
    - in ``"fine"``: if ``c > tau_out`` the stage becomes ``"coarse"`` (``tau_out > tau_in``: hysteresis);
    - in ``"coarse"``, with ``c_min`` the lowest cost of the coarse stage so far in the episode:
      if ``c > c_min + give_up`` the policy is making the two images less alike — it drives the
      camera away, as a policy does on a photograph unlike those it was trained on — so the
      stage becomes ``"fine"`` for the rest of the episode (the fine stage then works from
      wherever the camera is, however large the cost; ``give_up=None``: never);
    - the command is that of the stage after the update.

    ``tau_in`` must lie inside the fine stage's basin of convergence with margin, and ``tau_out``
    above any cost the fine stage passes through on its way to the goal, so that a converging
    fine stage is never interrupted. The defaults were measured on the coffee scene (227×227,
    free camera, 700 steps of 40 ms, the default PhotometricServo, 60 starts from the dataset,
    σ×2 and σ×4 spreads): from an initial cost below 2500 the fine stage alone reached < 1 mm and
    < 0.1° from 18 of 18 starts, from 2500–3000 from 5 of 9, above 3000 from 1 of 33; along every
    converging run the cost only decreased. ``tau_in = 1500`` sits at 0.6× the edge of that basin;
    ``tau_out = 3000``, the edge itself, gives up on the fine stage only once it has left the
    basin, and the 2× gap keeps the stage from chattering. The cost scales with the texture's
    contrast (2·var(I*) = 7441 on coffee, 9250 on astronaut), hence relative thresholds: 1500 and
    3000 on coffee are 0.20 and 0.40 of its contrast. In those units coffee's basin edge is ≈ 0.34
    and astronaut's ≈ 0.42 (4 of 4 starts below, 2 of 4 in 0.5–0.6, 20 dataset and σ×2 starts), so
    τ_in = 0.20 holds on both.

    ``give_up`` = 0.15 lies above every rise of the cost along the coarse stage of a policy on
    the photograph it was trained on (it never fired on 60 `wide` and `large` coffee starts,
    README, issue 11 findings). On an unseen photograph it fires late or not at all: such a
    policy can lower the cost while it moves the camera away.

    Attributes: ``stage`` (the stage that produced the last command), ``switches`` (number of stage
    changes since the last reset), ``gave_up`` (the call at which the coarse stage was dropped, or
    None), ``stages`` and ``costs`` (per call, since the last reset).
    The state persists across calls: call :meth:`reset` before each new episode.
    """

    def __init__(self, coarse: Controller, fine: Controller, tau_in: float = TAU_IN, tau_out: float = TAU_OUT,
                 cost: Callable[[np.ndarray, np.ndarray], float] | None = None, name: str | None = None,
                 give_up: float | None = GIVE_UP):
        if not (callable(coarse) and callable(fine)):
            raise ValueError(f"coarse and fine must be callables (current, desired) → twist, got {type(coarse).__name__} and {type(fine).__name__}")
        if cost is None:
            if not (callable(getattr(fine, "cost", None)) and callable(getattr(fine, "contrast", None))):
                raise ValueError("fine has no cost(current, desired) and contrast(desired) methods: pass cost= explicitly")

            def cost(current: np.ndarray, desired: np.ndarray) -> float:
                return fine.cost(current, desired) / fine.contrast(desired)
        if not (math.isfinite(tau_in) and math.isfinite(tau_out) and 0 <= tau_in < tau_out):
            raise ValueError(f"thresholds must be finite with 0 ≤ tau_in < tau_out, got tau_in={tau_in}, tau_out={tau_out}")
        if give_up is not None and not (math.isfinite(give_up) and give_up > 0):
            raise ValueError(f"give_up must be finite and > 0 (or None: never), got {give_up}")
        self.coarse, self.fine, self.cost = coarse, fine, cost
        self.tau_in, self.tau_out = float(tau_in), float(tau_out)
        self.give_up = None if give_up is None else float(give_up)
        self.name = name or f"coarse-to-fine({getattr(coarse, 'name', 'coarse')}→{getattr(fine, 'name', 'fine')})"
        self.reset()

    def reset(self) -> None:
        """Back to the coarse stage, with empty per-call records (start of an episode)."""
        self.stage = "coarse"
        self.switches = 0
        self.gave_up: int | None = None
        self._lowest = math.inf
        self.stages: list[str] = []
        self.costs: list[float] = []

    def check_scene(self, scene) -> None:
        """Refuses a scene that either stage cannot take."""
        from .servo import check_fits

        for stage in (self.coarse, self.fine):
            check_fits(stage, scene)

    def update(self, c: float) -> str:
        """Applies the switch rule to the cost ``c`` and returns the stage in charge."""
        if self.stage == "coarse":
            self._lowest = min(self._lowest, c)
            drives_away = self.give_up is not None and c > self._lowest + self.give_up
            if drives_away:
                self.gave_up = len(self.stages)
            if c < self.tau_in or drives_away:
                self.stage, self.switches = "fine", self.switches + 1
        elif self.stage == "fine" and c > self.tau_out and self.gave_up is None:
            self.stage, self.switches = "coarse", self.switches + 1
        self.stages.append(self.stage)
        self.costs.append(float(c))
        return self.stage

    def __call__(self, current: np.ndarray, desired: np.ndarray) -> np.ndarray:
        stage = self.update(float(self.cost(current, desired)))
        controller = self.fine if stage == "fine" else self.coarse
        return np.asarray(controller(current, desired), np.float64)

    def report(self) -> dict:
        """Per-episode record for ``EpisodeResult.extra``: switches, steps per stage, first fine step,
        the step at which the coarse stage was given up (or None)."""
        first = self.stages.index("fine") if "fine" in self.stages else None
        return {"switches": self.switches, "coarse_steps": self.stages.count("coarse"),
                "fine_steps": self.stages.count("fine"), "first_fine_step": first, "gave_up_step": self.gave_up}


__all__ = ["CoarseToFine", "TAU_IN", "TAU_OUT", "GIVE_UP"]
