"""Trajectory learning from several demonstrations (seed 002 §VI; Coates, Abbeel & Ng, ICML 2008).

``learn(demos)`` merges ``N_k×6`` twist-coordinate trajectories recorded at different speeds into
one nominal trajectory with its variance and each demonstration's time alignment: EM over a hidden
trajectory (extended Kalman smoothing, closed-form noise updates) alternated with step-constrained
DTW. Modules: ``lie`` (SE(3) adjoint, inverse left Jacobian), ``dynamics`` (composition and
eq. 16 process models), ``kalman`` (RTS smoother), ``alignment`` (DTW), ``learn`` (the EM),
``poses`` (``learn_poses``: SE(3) pose trajectories in a chart about a reference trajectory, for
tasks that turn through π), ``baseline`` (DTW to one demonstration, then average), ``synthetic`` (warped test data and its
scoring), ``plot`` (seed 002 Fig. 5).
"""

from .baseline import dtw_average
from .dynamics import DYNAMICS
from .learn import Fit, LearnedTrajectory, fit_aligned, hidden_length, learn
from .plot import plot_learned
from .poses import PoseTrajectory, learn_poses

__all__ = ["learn", "learn_poses", "PoseTrajectory", "fit_aligned", "hidden_length", "Fit", "LearnedTrajectory", "dtw_average", "plot_learned", "DYNAMICS"]
