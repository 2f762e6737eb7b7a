"""UR5 (CB3) kinematics of the simulator, vectorized (standard DH of ``shared/CONVENTIONS.md``)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .. import _core
from .._io import batch


def ur5_forward(q: ArrayLike) -> np.ndarray:
    """Base→flange transforms ``(..., 4, 4)`` of joint vectors ``(..., 6)`` (rad)."""
    lead, (flat,) = batch([(q, [(6,)], "q")])
    return _core.ur5_forward(flat).reshape(lead + (4, 4))


def ur5_jacobian(q: ArrayLike) -> np.ndarray:
    """Geometric Jacobians ``(..., 6, 6)`` in the base frame, rows (v of the flange origin; ω)."""
    lead, (flat,) = batch([(q, [(6,)], "q")])
    return _core.ur5_jacobian(flat).reshape(lead + (6, 6))
