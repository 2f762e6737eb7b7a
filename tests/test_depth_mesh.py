"""The depth-map mesh and its flat-cell merge, against analytic planes and the unmerged grid."""

import numpy as np
import pytest

from fusionservo import geometry as g
from fusionservo.data.depth_mesh import MAX_TEXEL_SHIFT, grid_mesh
from fusionservo.data.mesh_scene import DEFAULT_FLAT_TOLERANCE, MeshScene, motorcycle, scene_from_mesh_description

K = np.array([[70.0, 0, 40.0], [0, 70.0, 32.0], [0, 0, 1]])


def rays(h: int, w: int) -> np.ndarray:
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    return np.stack([u, v, np.ones_like(u)], -1).astype(np.float64) @ np.linalg.inv(K).T


def plane_depth(h: int, w: int, n: np.ndarray, d: float) -> np.ndarray:
    """Depth of the plane n·X = d along each pixel's ray (Z of X = Z·K⁻¹(u, v, 1))."""
    return d / (rays(h, w) @ n)


def bumpy_depth(h: int = 65, w: int = 81) -> np.ndarray:
    """A slanted wall with a bump in one corner and a box in front: flat, curved and a jump."""
    z = plane_depth(h, w, np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0]), 1.0)
    v, u = np.mgrid[:h, :w]
    z -= 0.05 * np.exp(-((u - 60.0) ** 2 + (v - 15.0) ** 2) / 60.0)
    z[35:55, 10:30] = 0.6
    return z


def ramp(h: int, w: int) -> np.ndarray:
    """R = 3u, G = 3v: a bilinear fetch returns 3× the texture coordinate it is given."""
    v, u = np.mgrid[:h, :w]
    return np.stack([3 * u, 3 * v, np.full_like(u, 128)], -1).astype(np.uint8)


def inverse_depth_at_texels(positions: np.ndarray, texcoords: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex's 1/Z and that of the depth map at the pixel it carries."""
    u, v = texcoords.round().astype(int).T
    return 1 / positions[:, 2], 1 / depth[v, u]


def test_a_slanted_plane_merges_into_a_few_cells_on_the_plane():
    h, w = 65, 81
    n = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
    depth = plane_depth(h, w, n, 0.8)
    full = grid_mesh(depth, K, 1, 0.05)
    positions, texcoords, triangles = grid_mesh(depth, K, 1, 0.05, 1e-3)
    assert len(full[2]) == 2 * 64 * 80
    # Cells of 4–8 pixels at this slant: larger ones would shift the texture more than MAX_TEXEL_SHIFT.
    assert len(triangles) < len(full[2]) / 10
    np.testing.assert_allclose(positions @ n, 0.8, rtol=1e-12)
    proj = positions @ K.T
    np.testing.assert_allclose(proj[:, :2] / proj[:, 2:], texcoords, atol=1e-9)
    # Seen from an oblique camera, both meshes give the plane's depth and, within the texture
    # shift allowed, the same texture coordinates.
    rgb = ramp(h, w)
    merged, grid = (MeshScene.from_rgbd("p", rgb, depth, K, 1, flat_tolerance=t, reference_pose=np.zeros(6)) for t in (1e-3, 0))
    pose = np.array([0.08, -0.05, -0.1, 0.1, -0.15, 0.05])
    a, b = merged.render_rgbd(pose), grid.render_rgbd(pose)
    np.testing.assert_array_equal(a.mask, b.mask)
    np.testing.assert_allclose(a.depth, b.depth, rtol=1e-6)
    shift = np.abs(a.rgb[..., :2].astype(int) - b.rgb[..., :2]) / 3
    assert shift.max() <= MAX_TEXEL_SHIFT + 1 / 3  # ± 1 level of rounding in each


def test_curved_cells_stay_within_the_tolerance_and_the_mesh_has_no_cracks():
    depth = bumpy_depth()
    tol = 2e-3
    full = grid_mesh(depth, K, 1, 0.05)
    positions, texcoords, triangles = grid_mesh(depth, K, 1, 0.05, tol)
    assert len(triangles) < len(full[2]) / 3
    mine, truth = inverse_depth_at_texels(positions, texcoords, depth)
    err = np.abs(mine - truth) / truth
    assert err.max() <= tol * (1 + 1e-9)
    # Vertices on merged cells' edges (T-junctions) moved, so the crack test below has some.
    assert (err > 1e-9).sum() > 10
    rgb = ramp(*depth.shape)
    merged, grid = (MeshScene.from_rgbd("b", rgb, depth, K, 1, flat_tolerance=t, reference_pose=np.zeros(6)) for t in (tol, 0))
    for pose in ([0.1, 0.05, -0.1, 0.1, -0.2, 0.1], [-0.15, 0.0, 0.05, -0.05, 0.2, -0.1]):
        a, b = merged.render_rgbd(np.array(pose)), grid.render_rgbd(np.array(pose))
        # A crack would let the background through where the grid mesh shows the wall; the
        # box's silhouette may move by the tolerance, so its 1-pixel band is left out.
        band = np.zeros_like(b.mask, bool)
        edge = b.mask != np.roll(b.mask, 1, 0)
        edge |= b.mask != np.roll(b.mask, 1, 1)
        for s in (-1, 0, 1):
            for t in (-1, 0, 1):
                band |= np.roll(np.roll(edge, s, 0), t, 1)
        assert (b.mask > 0).mean() > 0.5
        np.testing.assert_array_equal(a.mask[~band], b.mask[~band])
        both = (a.mask > 0) & (b.mask > 0)
        assert np.nanmax(np.abs(a.depth[both] - b.depth[both]) / b.depth[both]) <= tol * 1.01
        assert (np.abs(a.rgb[..., :2].astype(int) - b.rgb[..., :2])[both] / 3).max() <= MAX_TEXEL_SHIFT + 1 / 3


def test_no_cell_merges_across_unknown_depth_or_a_jump():
    depth = bumpy_depth()
    depth[5:9, 5:60] = np.nan
    positions, texcoords, triangles = grid_mesh(depth, K, 1, 0.05, 1e-2)
    assert np.isfinite(positions).all()
    # Every triangle spans depths within the jump limit, as the unmerged grid's do.
    z = positions[triangles, 2]
    assert (z.max(1) <= z.min(1) * 1.05).all()
    mine, truth = inverse_depth_at_texels(positions, texcoords, depth)
    assert np.isfinite(truth).all()


def test_bad_tolerances_say_what_was_expected():
    for bad in (-1e-3, float("nan"), "0.01", None, True):
        with pytest.raises(ValueError, match="flat_tolerance must be a number ≥ 0"):
            grid_mesh(bumpy_depth(), K, 1, 0.05, bad)
    with pytest.raises(ValueError, match="flat_tolerance must be a number ≥ 0"):
        MeshScene.from_rgbd("b", ramp(65, 81), bumpy_depth(), K, flat_tolerance="fine")
    # A depth map of one row has no cell to merge, and says so as the plain grid does.
    with pytest.raises(ValueError, match="no triangle"):
        grid_mesh(np.ones((1, 5)), K, 1, 0.05, 1e-3)


def test_loaded_scenes_record_their_tolerance_and_older_datasets_rebuild_their_grid():
    scene = MeshScene.load("rgbd:motorcycle", 227)
    described = scene.describe()
    assert described["mesh"]["flat_tolerance"] == DEFAULT_FLAT_TOLERANCE
    assert scene_from_mesh_description(described).objects[0].mesh.n_triangles == scene.objects[0].mesh.n_triangles
    older = {**described, "mesh": {k: v for k, v in described["mesh"].items() if k != "flat_tolerance"}}
    grid = MeshScene.load("rgbd:motorcycle", 227, flat_tolerance=0.0)
    assert scene_from_mesh_description(older).objects[0].mesh.n_triangles == grid.objects[0].mesh.n_triangles
    assert grid.objects[0].mesh.n_triangles > scene.objects[0].mesh.n_triangles


def test_the_merged_motorcycle_renders_as_its_grid_does():
    merged, cap = motorcycle(step=4)
    grid = motorcycle(step=4, flat_tolerance=0.0)[0]
    assert merged.objects[0].mesh.n_triangles < 0.6 * grid.objects[0].mesh.n_triangles
    pose = g.pose_to_matrix(merged.reference_pose) @ cap.right_pose
    a, b = merged.render_rgbd(pose, cap.K_right), grid.render_rgbd(pose, cap.K_right)
    both = (a.mask > 0) & (b.mask > 0)
    assert both.mean() > 0.99 * (b.mask > 0).mean()
    err = ((a.rgb.astype(float) - b.rgb) ** 2)[both].mean()
    assert 10 * np.log10(255**2 / err) > 45
