"""Synthetic hand-eye pairs from the simulator: the UR5's forward kinematics
(:func:`fusionservo.loop.sim.ur5_forward`) at random joint configurations, the simulator's camera
mount (``flangeTcamera`` of ``fusionservo-sim``, :func:`sim_mount`) and a calibration target fixed
in the base frame, seen by the camera; optional Gaussian noise on the target poses.

``python -m fusionservo.calibration.synthetic --out pairs.npz [--n 20] [--noise-mm 0.5]
[--noise-deg 0.05] [--seed 0]`` writes a pairs file for ``fusionservo calibrate-hand-eye``,
with the true mount as ``e_T_c_reference``.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from .. import _core
from .. import geometry as g
from ..loop.sim import ur5_forward

#: Joint configuration the poses are drawn around: the wrist bent so the flange looks ahead and down.
NOMINAL_Q = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
#: The target stands this far (m) along the camera's optical axis at the nominal configuration.
TARGET_DISTANCE = 0.4


def sim_mount() -> np.ndarray:
    """The simulator's default camera mount ``eTc`` (``flangeTcamera``, 4×4): camera axes along the
    flange's, origin 5 cm out along the flange z (``fusionservo_sim::robot::default_hand_eye``)."""
    return np.asarray(_core.loop_defaults()["ur5_hand_eye"], float).reshape(4, 4)


def synthetic_pairs(n: int, seed: int, noise_m: float = 0.0, noise_rad: float = 0.0, spread_rad: float = 0.4,
                    mount: np.ndarray | None = None) -> dict:
    """``n`` pairs ``{"b_T_e", "c_T_t", "e_T_c_reference"}``: joints uniform within ±``spread_rad``
    of :data:`NOMINAL_Q`, the target at :data:`TARGET_DISTANCE` in front of the nominal camera, and
    each ``cTt`` perturbed as ``exp([δθ]×)·R, t + δt`` with δθ, δt ~ N(0, ``noise_rad``²),
    N(0, ``noise_m``²) per component (the target-pose estimate is the noisy measurement; the
    arm's own pose is taken as exact). One generator seeded by ``seed`` draws everything."""
    if n < 1 or noise_m < 0 or noise_rad < 0 or spread_rad <= 0:
        raise ValueError(f"need n ≥ 1, noise ≥ 0 and spread > 0, got n={n}, noise=({noise_m}, {noise_rad}), spread={spread_rad}")
    x = sim_mount() if mount is None else np.asarray(mount, float)
    rng = np.random.default_rng(seed)
    q = np.asarray(NOMINAL_Q) + rng.uniform(-spread_rad, spread_rad, (n, 6))
    b_T_e = ur5_forward(q)
    ahead = np.eye(4)
    ahead[2, 3] = TARGET_DISTANCE
    b_T_t = ur5_forward(np.asarray(NOMINAL_Q)) @ x @ ahead
    c_T_t = np.linalg.inv(b_T_e @ x) @ b_T_t
    if noise_rad > 0 or noise_m > 0:
        c_T_t[:, :3, :3] = g.so3_exp(rng.normal(0.0, noise_rad, (n, 3))) @ c_T_t[:, :3, :3]
        c_T_t[:, :3, 3] += rng.normal(0.0, noise_m, (n, 3))
    return {"b_T_e": b_T_e, "c_T_t": c_T_t, "e_T_c_reference": x}


def main(argv: list[str] | None = None) -> int:
    """Writes a synthetic pairs file (see the module's docstring)."""
    ap = argparse.ArgumentParser(prog="python -m fusionservo.calibration.synthetic", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="pairs file to write (.npz)")
    ap.add_argument("--n", type=int, default=20, help="pairs (default 20)")
    ap.add_argument("--noise-mm", type=float, default=0.0, help="σ of the target translation noise, mm (default 0)")
    ap.add_argument("--noise-deg", type=float, default=0.0, help="σ of the target rotation noise, degrees (default 0)")
    ap.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    args = ap.parse_args(argv)
    pairs = synthetic_pairs(args.n, args.seed, args.noise_mm / 1000, math.radians(args.noise_deg))
    if not args.out.endswith(".npz"):
        ap.error(f"--out must end in .npz, got {args.out}")
    np.savez(args.out, **pairs)
    print(f"{args.n} pairs written to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
