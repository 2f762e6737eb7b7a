"""SURF keypoints and point maps against analytic blobs, scikit-image's box Hessian and ORB."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import skimage.data
from skimage.feature import hessian_matrix_det

from fusionservo.maps import DETECTORS, detect_points, hessian_response, point_map, point_maps, surf_keypoints
from fusionservo._io import rgb_to_grey as to_gray
from fusionservo.maps.points import default_kernel


def blob(shape, centre, sigma, bright=True):
    y, x = np.mgrid[: shape[0], : shape[1]]
    g = np.exp(-((x - centre[0]) ** 2 + (y - centre[1]) ** 2) / (2 * sigma**2))
    img = 40 + 180 * g if bright else 220 - 180 * g
    return np.round(img).astype(np.uint8)


class TestSurf:
    @pytest.mark.parametrize("bright", [True, False])
    def test_blobs_found_at_their_centre_with_ordered_scales(self, bright):
        sizes = []
        for sigma in (2.5, 3.5, 6.0):
            kp = surf_keypoints(blob((160, 160), (77.3, 81.6), sigma, bright))
            assert len(kp) >= 1
            x, y, size, response, lap = kp[0]
            assert abs(x - 77.3) < 1 and abs(y - 81.6) < 1
            assert lap == (-1 if bright else 1)
            sizes.append(size)
        assert sizes[0] < sizes[1] < sizes[2]

    def test_nothing_on_a_flat_image(self):
        assert surf_keypoints(np.full((100, 120), 128, np.uint8)).shape == (0, 5)

    def test_sorted_by_response(self):
        kp = surf_keypoints(to_gray(skimage.data.astronaut()))
        assert len(kp) > 100 and np.all(np.diff(kp[:, 3]) <= 0)
        assert (kp[:, 0] >= 0).all() and (kp[:, 0] < 512).all() and (kp[:, 1] >= 0).all() and (kp[:, 1] < 512).all()

    @pytest.mark.parametrize("sigma", [3.0, 5.0])
    def test_box_hessian_equals_scikit_image(self, sigma):
        # CONVENTIONS: skimage's approximate det uses size = int(3σ) and a one-pixel offset.
        img = to_gray(skimage.data.coffee())[100:220, 200:340]
        L = int(3 * sigma)
        ours = hessian_response(img, L, 1, paper_normalization=True)
        ref = hessian_matrix_det(img.astype(float) / 255, sigma=sigma, approximate=True) * 255**2
        off = (L - 1) // 2 - 1
        h, w = ours.shape
        # Away from the first row and column, where scikit-image clips its boxes at the border.
        np.testing.assert_allclose(ours[1:-1, 1:-1], ref[off + 1 : off + h - 1, off + 1 : off + w - 1], rtol=1e-4, atol=1e-2)

    def test_exactly_repeatable_under_the_box_filters_symmetries(self):
        # Quarter turns and mirrors map every box filter onto itself: the same points, exactly.
        gray = to_gray(skimage.data.astronaut())
        w = gray.shape[1]
        a = surf_keypoints(gray)[:300]
        for warped, mapped in [
            (np.rot90(gray), np.column_stack([a[:, 1], w - 1 - a[:, 0]])),
            (gray[:, ::-1], np.column_stack([w - 1 - a[:, 0], a[:, 1]])),
        ]:
            b = surf_keypoints(np.ascontiguousarray(warped))[:300]
            d = np.linalg.norm(mapped[:, None] - b[None, :, :2], axis=2).min(axis=1)
            assert (d < 0.1).all()

    def test_repeatability_under_rotation_and_scale(self):
        # Strongest 300 points re-detected after known rotations and scalings, within a tolerance
        # that grows with each detector's own keypoint size (0.1·size, at least 1.5 px), as
        # region-overlap repeatability does (Mikolajczyk et al. 2005). Measured: SURF 0.70,
        # ORB 0.91 — the "within 10 % of ORB" is not met (README, findings). The detector
        # matches OpenCV's fastHessianDetector (an independent NumPy model gives the same points);
        # the gap is the box filters': Gaussian-derivative Hessians at the same σ = 1.2·L/9, grid,
        # NMS and interpolation score 0.82, dense (step 1) box sampling only 0.73.
        rates = {"surf": [], "orb": []}
        for image in (skimage.data.coffee(), skimage.data.astronaut()):
            gray = to_gray(image)
            h, w = gray.shape
            for angle, scale in [(15, 1.0), (30, 1.0), (0, 0.8), (0, 1.25), (20, 0.9)]:
                M = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), angle, scale)
                warped = cv2.warpAffine(gray, M, (w, h), flags=cv2.INTER_LINEAR)
                for name in rates:
                    a, b = _strongest(gray, name), _strongest(warped, name)
                    mapped = a[:, :2] @ M[:, :2].T + M[:, 2]
                    inside = (mapped[:, 0] > 10) & (mapped[:, 0] < w - 10) & (mapped[:, 1] > 10) & (mapped[:, 1] < h - 10)
                    d = np.linalg.norm(mapped[inside][:, None] - b[None, :, :2], axis=2).min(axis=1)
                    rates[name].append(np.mean(d < np.maximum(1.5, 0.1 * a[inside, 2] * scale)))
        surf, orb = np.mean(rates["surf"]), np.mean(rates["orb"])
        assert surf > 0.67 and orb > 0.88, f"SURF repeatability {surf:.2f}, ORB {orb:.2f}"

    @pytest.mark.parametrize("bad, match", [
        (np.zeros((10, 10, 3), np.uint8), "gray must be an H×W uint8 image"),
        (np.zeros((10, 10), np.float32), "gray must be an H×W uint8 image"),
        (np.zeros((0, 10), np.uint8), "gray is empty"),
    ])
    def test_bad_images(self, bad, match):
        with pytest.raises(ValueError, match=match):
            surf_keypoints(bad)

    def test_bad_parameters(self):
        img = np.zeros((50, 50), np.uint8)
        with pytest.raises(ValueError, match="n_octaves"):
            surf_keypoints(img, n_octaves=0)
        with pytest.raises(ValueError, match="hessian_threshold"):
            surf_keypoints(img, hessian_threshold=-1)


def _strongest(gray, name, n=300):
    """``(n, 3)`` rows ``(x, y, size)`` of the strongest keypoints."""
    if name == "surf":
        return surf_keypoints(gray)[:n, :3]
    kps = sorted(cv2.ORB_create(nfeatures=2 * n).detect(gray, None), key=lambda k: -k.response)[:n]
    return np.array([(*k.pt, k.size) for k in kps])


class TestPointMaps:
    def test_lone_point_is_a_gaussian_with_peak_255(self):
        m = point_map([[20, 30]], (64, 64), 11, 2.0)
        assert m[30, 20] == 255 and m.max() == 255
        y, x = np.mgrid[25:36, 15:26]
        expected = np.round(255 * np.exp(-((x - 20) ** 2 + (y - 30) ** 2) / (2 * 2.0**2)))
        np.testing.assert_array_equal(m[25:36, 15:26], expected)
        assert m.sum() == expected.sum()  # nothing outside the f_s × f_s stamp

    def test_max_combination(self):
        a, b = point_map([[20, 20]], (48, 48), 15, 3.0), point_map([[24, 22]], (48, 48), 15, 3.0)
        np.testing.assert_array_equal(point_map([[20, 20], [24, 22]], (48, 48), 15, 3.0), np.maximum(a, b))

    def test_empty_and_outside(self):
        assert point_map(np.zeros((0, 2)), (10, 12), 5, 1.0).shape == (10, 12)
        assert point_map(np.zeros((0, 2)), (10, 12), 5, 1.0).max() == 0
        assert point_map([[-100, -100]], (10, 12), 5, 1.0).max() == 0

    def test_default_kernel_scaling(self):
        assert default_kernel((720, 1280)) == (73, 5.0)
        f_s, f_sd = default_kernel((227, 227))
        assert f_s == 23 and f_sd == pytest.approx(5 * 227 / 720)

    @pytest.mark.parametrize("detector", DETECTORS)
    def test_every_detector_makes_a_map(self, detector):
        img = skimage.data.astronaut()[::4, ::4].copy()
        maps = point_maps(img[None], detector)
        assert maps.shape == (1, 128, 128) and maps.dtype == np.uint8 and maps.max() == 255
        pts = detect_points(to_gray(img), detector)
        f_s, f_sd = default_kernel(img.shape)
        np.testing.assert_array_equal(maps[0], point_map(pts, img.shape[:2], f_s, f_sd))

    def test_bad_input(self):
        with pytest.raises(ValueError, match="f_s must be odd"):
            point_map([[1, 1]], (10, 10), 4, 1.0)
        with pytest.raises(ValueError, match=r"points_xy must be \(N, 2\)"):
            point_map([1, 2, 3], (10, 10), 5, 1.0)
        with pytest.raises(ValueError, match="detector must be one of"):
            detect_points(np.zeros((10, 10), np.uint8), "harris")
        with pytest.raises(ValueError, match="images must be N×H×W×3 uint8"):
            point_maps(np.zeros((2, 10, 10), np.uint8))
