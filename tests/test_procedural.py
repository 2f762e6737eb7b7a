"""Procedural training textures (issue 11): dead leaves, a function of the seed, loadable as a scene."""

from __future__ import annotations

import numpy as np
import pytest

from fusionservo.data.procedural import dead_leaves, disc_radii
from fusionservo.data.scene import Scene, load_image


def test_dead_leaves_is_a_function_of_the_seed_and_covers_the_plane():
    a, b, c = dead_leaves(3, size=96), dead_leaves(3, size=96), dead_leaves(4, size=96)
    assert a.shape == (96, 96, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # Many overlapping discs: hundreds of colours, none (the background's least of all) over a third.
    colours, counts = np.unique(a.reshape(-1, 3), axis=0, return_counts=True)
    assert len(colours) > 200 and counts.max() < 96 * 96 / 3


def test_disc_radii_follow_the_power_law():
    from scipy.stats import kstest

    r_min, r_max = 3.0, 120.0
    radii = disc_radii(np.random.default_rng(0), 20000, r_min, r_max)
    assert radii.min() >= r_min and radii.max() <= r_max

    def cdf(r):
        return (r_min ** -2 - np.asarray(r) ** -2) / (r_min ** -2 - r_max ** -2)

    assert kstest(radii, cdf).pvalue > 0.01
    # Against a uniform law on the same interval the test must fail.
    assert kstest(np.random.default_rng(0).uniform(r_min, r_max, 20000), cdf).pvalue < 1e-6


def test_dead_leaves_scene_spec():
    np.testing.assert_array_equal(load_image("dead-leaves:5"), dead_leaves(5))
    scene = Scene.load("dead-leaves:5", 40)
    assert scene.render(scene.reference_pose).shape == (40, 40, 3)
    for bad in ("dead-leaves:", "dead-leaves:-1", "dead-leaves:x"):
        with pytest.raises(ValueError, match="dead-leaves:SEED"):
            load_image(bad)
    with pytest.raises(ValueError, match="seed must be an integer"):
        dead_leaves(-1)
    with pytest.raises(ValueError, match="r_min < r_max"):
        dead_leaves(0, r_min=5, r_max=4)
