"""Named servoing scenarios: start and desired camera poses from the papers and from ViSP."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Scenario:
    """A desired and an initial world-frame camera pose ``(x, y, z, φ, θ, ψ)`` and where they come from."""

    name: str
    desired: tuple[float, ...]
    initial: tuple[float, ...]
    source: str

    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        """``(initial, desired)`` as float64 6-vectors."""
        return np.array(self.initial, float), np.array(self.desired, float)


#: Seed 000 §4.3 (Fig. 7): the UR5 online test, desired pose = the dataset's reference pose.
SEED000_ONLINE = Scenario(
    name="seed000-online",
    desired=(-0.46224, -0.45865, 0.74603, 0.07905, -0.01007, -0.84502),
    initial=(-0.47159, -0.46760, 0.54849, -0.02763, 0.26327, -1.26799),
    source="seed 000 §4.3, Fig. 7",
)



@dataclass(frozen=True)
class VispScenario:
    """A ViSP simulated example on a free-flying camera, with its poses, gain and timing.

    ViSP writes camera poses as ``cMo`` (the object seen from the camera) with a θu rotation
    vector; the world frame here is the object frame, so ``wTc = cMo⁻¹``.
    """

    name: str
    lam: float
    c_m_o: tuple[float, ...]  # initial (tx, ty, tz, θux, θuy, θuz)
    cd_m_o: tuple[float, ...]  # desired
    iterations: int
    dt: float
    interaction: str
    source: str

    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        """``(initial, desired)`` world-frame camera poses as 4×4 matrices."""
        from .. import geometry as g

        def w_t_c(v):
            m = np.eye(4)
            m[:3, :3] = g.so3_exp(v[3:])
            m[:3, 3] = v[:3]
            return np.linalg.inv(m)

        return w_t_c(np.array(self.c_m_o)), w_t_c(np.array(self.cd_m_o))


_DEG = np.pi / 180
VISP_IBVS_4PTS = VispScenario(
    "visp-ibvs-4pts", 0.5, (0.15, -0.1, 1.0, 10 * _DEG, -10 * _DEG, 50 * _DEG), (0, 0, 0.75, 0, 0, 0),
    150, 0.040, "current", "ViSP tutorial-ibvs-4pts.cpp: square of 0.2 m, vpServo::CURRENT, λ = 0.5, 40 ms",
)
VISP_3D_CDMC = VispScenario(
    "visp-servoSimu3D-cdMc", 1.0, (0.1, 0.2, 2.0, 20 * _DEG, 10 * _DEG, 50 * _DEG), (0, 0, 1.0, 0, 0, 0),
    200, 0.040, "current", "ViSP servoSimu3D_cdMc_CamVelocity.cpp: s = (c*t_c, θu(c*R_c)), λ = 1, 40 ms",
)

SCENARIOS = {s.name: s for s in (SEED000_ONLINE, VISP_IBVS_4PTS, VISP_3D_CDMC)}


def relative_start(scenario: Scenario, reference_pose: np.ndarray) -> np.ndarray:
    """The scenario's start pose moved onto a scene: ``wTc_ref · (Tdes⁻¹ Tinit)`` as a 4×4.

    Seed 000's poses are in its UR5's base frame; only their relative displacement carries over.
    """
    from .. import geometry as g

    initial, desired = scenario.poses()
    delta = np.linalg.inv(g.pose_to_matrix(desired)) @ g.pose_to_matrix(initial)
    ref = g.pose_to_matrix(reference_pose) if np.shape(reference_pose) == (6,) else np.asarray(reference_pose)
    return ref @ delta
