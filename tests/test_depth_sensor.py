"""The depth-camera model: noise that grows with Z², dropout at its rate, losses at depth edges
and silhouettes, determinism."""

import numpy as np
import pytest

from fusionservo.data.depth_sensor import DepthSensor

QUIET = {"edge_jump": np.inf, "silhouette_px": 0, "dropout": 0.0}


def test_noise_grows_with_the_square_of_depth():
    sensor = DepthSensor(noise_per_m=0.01, **QUIET)
    for z in (1.0, 2.0, 3.0):
        reading = sensor.apply(np.full((300, 300), z), seed=3).astype(np.float64)
        assert np.isfinite(reading).all()
        sigma = 0.01 * z**2
        # 90,000 samples: the std is within 2 % and the mean within 4 standard errors.
        assert reading.std() == pytest.approx(sigma, rel=0.02)
        assert abs(reading.mean() - z) < 4 * sigma / 300


def test_stereo_noise_is_the_disparity_error_through_the_baseline():
    s = DepthSensor.stereo(focal_px=600.0, baseline_m=0.05, disparity_sigma_px=0.15)
    assert s.noise_per_m == pytest.approx(0.15 / 30.0)
    with pytest.raises(ValueError, match="baseline_m > 0"):
        DepthSensor.stereo(600.0, 0.0)


def test_dropout_loses_its_share_of_pixels_independently():
    p, n = 0.1, 200 * 200
    lost = np.isnan(DepthSensor(noise_per_m=0.0, **{**QUIET, "dropout": p}).apply(np.ones((200, 200)), seed=1))
    assert abs(lost.mean() - p) < 4 * np.sqrt(p * (1 - p) / n)
    # Rows and columns alike: no structure (each half within the same bound).
    assert abs(lost[:100].mean() - lost[100:].mean()) < 8 * np.sqrt(p * (1 - p) / (n / 2))


def test_depth_edges_and_silhouettes_are_lost_and_smooth_slopes_kept():
    z = np.tile(np.linspace(1.0, 1.2, 40), (30, 1))  # 0.5 % per pixel: a slope, not an edge
    z[:, 20:] += 0.5  # a 40 % step between columns 19 and 20
    z[0, 0] = np.nan
    out = DepthSensor(edge_jump=0.05, silhouette_px=0, dropout=0.0, noise_per_m=0.0).apply(z)
    lost = np.isnan(out)
    assert lost[:, 19:21].all() and lost[0, 0] and lost[0, 1] and lost[1, 0]
    keep = np.ones_like(lost)
    keep[:, 19:21] = False
    keep[0, :2] = keep[1, 0] = False
    assert not lost[keep].any()
    np.testing.assert_array_equal(out[keep], z[keep].astype(np.float32))
    mask = np.zeros((30, 40), np.uint16)
    mask[10:20, 5:15] = 4
    flat = np.ones((30, 40))
    one = np.isnan(DepthSensor(edge_jump=np.inf, silhouette_px=1, dropout=0.0, noise_per_m=0.0).apply(flat, mask))
    assert one[9, 10] and one[10, 10] and not one[11, 10] and not one[8, 10]  # one pixel each side
    two = np.isnan(DepthSensor(edge_jump=np.inf, silhouette_px=2, dropout=0.0, noise_per_m=0.0).apply(flat, mask))
    assert two[8, 10] and two[11, 10] and not two[12, 10] and two.sum() > one.sum()


def test_readings_are_a_function_of_seed_and_frame():
    z = np.full((50, 50), 1.5)
    s = DepthSensor()
    a, b = s.apply(z, seed=7, frame=2), s.apply(z, seed=7, frame=2)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != s.apply(z, seed=7, frame=3).tobytes()


def test_bad_parameters_and_shapes_say_what_was_expected():
    with pytest.raises(ValueError, match="dropout must be a probability"):
        DepthSensor(dropout=1.0)
    with pytest.raises(ValueError, match="edge_jump must be > 0"):
        DepthSensor(edge_jump=0.0)
    with pytest.raises(ValueError, match="silhouette_px must be an integer"):
        DepthSensor(silhouette_px=-1)
    with pytest.raises(ValueError, match="depth must be H×W"):
        DepthSensor().apply(np.ones(5))
    with pytest.raises(ValueError, match="mask must be H×W"):
        DepthSensor().apply(np.ones((4, 4)), np.zeros((4, 5)))
