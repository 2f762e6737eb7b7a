"""Seed 002's se(3) object-pose features (issue 14): the twist coordinates of an object's pose
learned from RGB-D video without pose labels. ``lie``: SE(3) exponential in torch; ``warp``:
the rigid-motion warp of an object's pixels between frames (eqs. 2–4, corrected as
``shared/CONVENTIONS.md`` says); ``losses``: the photometric, depth-consistency, volume,
autoencoder, depth-reconstruction and benchmark losses (eqs. 5–9, 11–13).

Conventions: ``ξ = (v, ω)``, ``g_ξ = exp(ξ^)`` is ``cTo``, the object's pose in the camera frame
(object coordinates to camera coordinates); pixel-unit ``K`` with the pixel origin at the
top-left pixel's centre, as everywhere in the project.
"""
