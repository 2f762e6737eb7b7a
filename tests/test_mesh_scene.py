"""Mesh scenes and the RGB-D rasterizer from Python, against the homography renderer, analytic
depth and the real right view of the Middlebury pair."""

import json

import numpy as np
import pytest

from fusionservo import _core
from fusionservo import geometry as g
from fusionservo.data.depth_mesh import grid_mesh
from fusionservo.data.mesh_scene import MeshObject, MeshScene, motorcycle
from fusionservo.data.scene import Scene


def psnr(a: np.ndarray, b: np.ndarray, where: np.ndarray) -> float:
    err = ((a.astype(np.float64) - b.astype(np.float64)) ** 2)[where].mean()
    return float(10 * np.log10(255.0**2 / err))


def interior(mask: np.ndarray) -> np.ndarray:
    """Covered pixels whose four neighbours are covered too (the silhouette's band left out)."""
    m = mask > 0
    inner = m.copy()
    inner[1:-1, 1:-1] &= m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    inner[[0, -1], :] = False
    inner[:, [0, -1]] = False
    return inner


def test_a_planar_scene_as_a_mesh_renders_as_the_homography_does():
    scene = Scene.load("builtin:coffee", 64)
    mesh = MeshScene.from_planar(scene)
    rng = np.random.default_rng(0)
    poses = np.asarray(scene.reference_pose) + rng.normal(0, [0.02, 0.02, 0.03, 0.05, 0.05, 0.2], (6, 6))
    views, warped = mesh.render_rgbd(poses), scene.render(poses)
    mats = g.pose_to_matrix(poses)
    K_inv = np.linalg.inv(scene.K)
    for i in range(len(poses)):
        inner = interior(views.mask[i])
        assert inner.mean() > 0.3
        assert psnr(views.rgb[i], warped[i], inner) >= 45.0
        # Depth: the ray–plane intersection of each pixel's ray with z_w = 0.
        c_R, c_t = mats[i][:3, :3], mats[i][:3, 3]
        n_c, d_c = c_R.T @ scene.plane_normal, scene.plane_distance - scene.plane_normal @ c_t
        v, u = np.nonzero(views.mask[i])
        rays = np.c_[u, v, np.ones_like(u)] @ K_inv.T
        z = d_c / (rays @ n_c)
        np.testing.assert_allclose(views.depth[i][v, u], z, rtol=1e-6)
        assert np.isnan(views.depth[i][views.mask[i] == 0]).all()


def test_the_left_mesh_seen_from_the_right_camera_reproduces_the_real_right_image():
    # Middlebury's right image is data no one here made: the depth, the calibration and the
    # rasterizer must all be right for the left view's mesh to reproduce it.
    scene, cap = motorcycle(step=2)
    right = cap.right
    left_pose = g.pose_to_matrix(scene.reference_pose)
    view = scene.render_rgbd(left_pose @ cap.right_pose, cap.K_right)
    pair = scene.render_stereo(scene.reference_pose[None], cap.right_pose[0, 3], cap.K_right)
    assert pair[1].rgb.shape == (1,) + view.rgb.shape and pair[1].rgb[0].tobytes() == view.rgb.tobytes()
    seen = view.mask > 0
    assert seen.mean() > 0.7
    left_as_is = scene.render(left_pose)
    assert pair[0].rgb[0].tobytes() == left_as_is.tobytes()
    rendered, unwarped = psnr(view.rgb, right, seen), psnr(left_as_is, right, seen)
    assert rendered >= 25.0, f"{rendered:.1f} dB"
    assert rendered >= unwarped + 10.0, f"{rendered:.1f} dB against {unwarped:.1f} dB for the left image itself"
    # Motorcycle depths lie between 2 and 5 m (disparities 7–66 px at this scale).
    assert 1.9 < np.nanmin(view.depth) and np.nanmax(view.depth) < 5.2


def step_capture(h: int = 40, w: int = 50):
    """A capture of a box (0.5 m) in front of a wall (1 m): the depth jumps at the box's edge."""
    K = np.array([[60.0, 0, (w - 1) / 2], [0, 60.0, (h - 1) / 2], [0, 0, 1]])
    depth = np.ones((h, w))
    depth[10:25, 15:30] = 0.5
    depth[0, 0] = np.nan
    rgb = np.random.default_rng(1).integers(0, 256, (h, w, 3), dtype=np.uint8)
    return rgb, depth, K


def test_a_capture_seen_from_its_own_camera_gives_back_its_pixels_and_depths():
    rgb, depth, K = step_capture()
    scene = MeshScene.from_rgbd("capture", rgb, depth, K, reference_pose=np.zeros(6))
    view = scene.render_rgbd(np.zeros(6))
    seen = view.mask > 0
    np.testing.assert_array_equal(view.rgb[seen], rgb[seen])
    np.testing.assert_allclose(view.depth[seen], depth[seen], rtol=1e-6)
    # No triangle bridges the jump: no depth between the box and the wall, anywhere.
    assert not ((view.depth > 0.55) & (view.depth < 0.95)).any()
    # Seen from the side, the wall behind the box shows a hole (background) where the box hid it.
    side = scene.render_rgbd(np.array([0.15, 0, 0, 0, 0, 0.0]))
    assert (side.mask == 0).sum() > (view.mask == 0).sum() + 20


def test_grid_mesh_drops_cells_of_unknown_depth_and_keeps_the_rest():
    rgb, depth, K = step_capture()
    positions, texcoords, triangles = grid_mesh(depth, K, 1, 0.05)
    assert np.isfinite(positions).all() and triangles.max() < len(positions)
    # Every vertex back-projects to its pixel: K·X/Z gives the texel it carries.
    proj = positions @ K.T
    np.testing.assert_allclose(proj[:, :2] / proj[:, 2:], texcoords, atol=1e-9)
    coarse = grid_mesh(depth, K, 4, 0.05)
    assert len(coarse[2]) < len(triangles) / 10
    with pytest.raises(ValueError, match="no triangle"):
        grid_mesh(np.full((5, 5), np.nan), K, 1, 0.05)


def test_an_rgbd_capture_file_loads_with_zero_as_unknown_depth(tmp_path):
    rgb, depth, K = step_capture()
    depth0 = np.where(np.isnan(depth), 0.0, depth).astype(np.float32)
    np.savez(tmp_path / "cap.npz", rgb=rgb, depth=depth0, K=K)
    scene = MeshScene.load(str(tmp_path / "cap.npz"), step=1)
    assert scene.size == rgb.shape[:2]
    np.testing.assert_array_equal(scene.render(scene.reference_pose), MeshScene.from_rgbd("c", rgb, depth, K).render(scene.reference_pose))
    np.savez(tmp_path / "bad.npz", rgb=rgb, K=K)
    with pytest.raises(ValueError, match=r"lacks \['depth'\]"):
        MeshScene.load(str(tmp_path / "bad.npz"))
    with pytest.raises(ValueError, match="PATH.npz"):
        MeshScene.load("builtin:coffee")
    assert MeshScene.load(str(tmp_path / "cap.npz"), size=20).size == (20, 20)
    with pytest.raises(FileNotFoundError):
        MeshScene.load(str(tmp_path / "none.npz"))


def cube(half: float = 0.1) -> "_core.Mesh":
    corners = np.array([[x, y, z] for z in (-half, half) for y in (-half, half) for x in (-half, half)], np.float64)
    quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    tris = np.array([t for q in quads for t in ([q[0], q[1], q[2]], [q[0], q[2], q[3]])], np.uint32)
    return _core.Mesh(corners, np.zeros((8, 2)), tris, np.full((1, 1, 3), 200, np.uint8))


def test_objects_get_their_ids_and_bad_input_says_what_was_expected():
    K = np.array([[50.0, 0, 15.5], [0, 50.0, 11.5], [0, 0, 1]])
    box = cube()
    assert box.closed and box.n_triangles == 12
    near, far = np.eye(4), np.eye(4)
    near[:3, 3], far[:3, 3] = (0, 0, 0.6), (0.15, 0, 1.0)
    scene = MeshScene("boxes", [MeshObject(box, far, 2), MeshObject(box, near, 7)], K, (24, 32))
    view = scene.render_rgbd(np.zeros((2, 6)))
    assert view.rgb.shape == (2, 24, 32, 3) and view.depth.shape == view.mask.shape == (2, 24, 32)
    assert view.mask[0, 11, 15] == 7 and view.depth[0, 11, 15] == pytest.approx(0.5)
    assert set(np.unique(view.mask)) == {0, 2, 7}
    inside = np.eye(4)
    inside[:3, 3] = (0, 0, 0.62)
    with pytest.raises(ValueError, match="inside the closed mesh of object 7"):
        scene.render_rgbd(inside)
    with pytest.raises(ValueError, match="texture must be a 3-D uint8"):
        _core.Mesh(np.zeros((3, 3)), np.zeros((3, 2)), np.array([[0, 1, 2]], np.uint32), np.zeros((2, 2), np.uint8))
    with pytest.raises(ValueError, match="texture must be H×W×3"):
        _core.Mesh(np.zeros((3, 3)), np.zeros((3, 2)), np.array([[0, 1, 2]], np.uint32), np.zeros((2, 2, 4), np.uint8))
    with pytest.raises(ValueError, match="triangles must be a 2-D uint32"):
        _core.Mesh(np.zeros((3, 3)), np.zeros((3, 2)), np.array([[0, 1, 2]]), np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(ValueError, match="non-manifold"):
        _core.Mesh(np.eye(3)[[0, 1, 2, 2, 2]] + np.array([[0, 0, 0]] * 3 + [[0, 0, 1], [0, 0, 2]]), np.zeros((5, 2)),
                   np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]], np.uint32), np.zeros((1, 1, 3), np.uint8))
    with pytest.raises(ValueError, match="share the id 2"):
        MeshScene("dup", [MeshObject(box, far, 2), MeshObject(box, near, 2)], K, (24, 32))
    with pytest.raises(ValueError, match="pinhole"):
        MeshScene("k", [MeshObject(box, far, 1)], np.eye(3) * 0, (24, 32))
    with pytest.raises(ValueError, match="depth must be H×W"):
        MeshScene.from_rgbd("x", np.zeros((4, 4, 3), np.uint8), np.ones((4, 5)), K)


def test_frames_are_bit_identical_across_runs():
    scene = motorcycle(step=4)[0]
    poses = np.asarray(scene.reference_pose) + np.array([[0.01 * i, 0, 0, 0, 0.01, 0] for i in range(4)])
    a, b = scene.render_rgbd(poses), scene.render_rgbd(poses)
    assert a.rgb.tobytes() == b.rgb.tobytes() and a.depth.tobytes() == b.depth.tobytes() and a.mask.tobytes() == b.mask.tobytes()
    single = scene.render_rgbd(poses[2])
    assert single.depth.tobytes() == a.depth[2].tobytes()


def test_the_servo_loop_runs_on_a_mesh_scene_and_logs_its_depth(tmp_path):
    import base64
    import json

    from mcap.reader import make_reader

    from fusionservo.loop.servo import LoopSettings, iter_episodes

    rgb, depth, K = step_capture()
    scene = MeshScene.from_rgbd("capture", rgb, depth, K)
    ref = g.pose_to_matrix(scene.reference_pose)
    starts = ref @ g.pose_to_matrix(np.array([[0.01, -0.005, 0.01, 0.01, 0.0, 0.02]]))
    for controller in ("pbvs", "ibvs"):
        r = next(iter_episodes(scene, controller, starts, None, 0.5, LoopSettings(max_steps=400), tmp_path / controller, "t"))
        assert r.translation_error[-1] < 1e-3 < r.translation_error[0] and r.rotation_error[-1] < 1e-3, controller
    with open(r.mcap, "rb") as f:
        messages = [(ch.topic, json.loads(m.data)) for _, ch, m in make_reader(f).iter_messages(topics=["/camera/depth"])]
    assert len(messages) == len(r.poses)
    last = messages[-1][1]
    assert (last["encoding"], last["width"], last["height"]) == ("32FC1", 50, 40)
    logged = np.frombuffer(base64.b64decode(last["data"]), "<f4").reshape(40, 50)
    rendered = scene.render_rgbd(r.poses[-1]).depth
    np.testing.assert_array_equal(np.isnan(logged), np.isnan(rendered))
    np.testing.assert_array_equal(logged[~np.isnan(logged)], rendered[~np.isnan(rendered)])


def test_a_dataset_generated_from_a_capture_rebuilds_its_mesh_scene(tmp_path):
    import pickle

    from fusionservo.data.dataset import generate, load
    from fusionservo.data.fresh_pairs import FreshPairs
    from fusionservo.data.sampler import PoseSampler

    rgb, depth, K = step_capture()
    np.savez(tmp_path / "cap.npz", rgb=rgb, depth=np.nan_to_num(depth), K=K)
    scene = MeshScene.load(str(tmp_path / "cap.npz"), size=(32, 32))
    ds = generate(tmp_path / "ds", scene, n=6, progress=False)
    assert ds.meta["mesh"]["spec"] == str(tmp_path / "cap.npz") and ds.meta["plane"] is None
    again = ds.scene()
    assert isinstance(again, MeshScene) and again.size == (32, 32)
    np.testing.assert_array_equal(again.render(ds.poses), ds.images)
    np.testing.assert_array_equal(load(tmp_path / "ds").images[0], scene.render(ds.poses[0]))
    # Worker processes get the scene by pickle: rebuilt from its spec, it renders the same.
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(scene)).render(ds.poses), ds.images)
    pairs = FreshPairs(scene, PoseSampler(), 4, seed=0, epoch=0, lam=0.25, chunk=4)
    x, _ = pairs[1]
    assert x.shape == (6, 32, 32)
    np.testing.assert_array_equal((x[3:6] * 255).round().byte().numpy(), scene.render(pairs.current[1]).transpose(2, 0, 1))
    with pytest.raises(ValueError, match="built in code"):
        generate(tmp_path / "ds2", MeshScene.from_rgbd("c", rgb, depth, K), n=4, progress=False)


def test_a_policy_trains_and_rolls_out_on_a_mesh_scene(tmp_path):
    from fusionservo.data.dataset import generate
    from fusionservo.learn.dagger import dagger
    from fusionservo.learn.train import train

    rgb, depth, K = step_capture()
    np.savez(tmp_path / "cap.npz", rgb=rgb, depth=np.nan_to_num(depth), K=K)
    ds = generate(tmp_path / "ds", MeshScene.load(str(tmp_path / "cap.npz"), size=(32, 32)), n=8, progress=False)
    cfg = {"data": str(ds.root), "preset": "servo", "arch": "ribeiro", "input_size": 32, "batch_size": 8, "epochs": 1,
           "train_pairs_per_epoch": 16, "val_pairs": 8, "eval_pairs": 8, "norm_pairs": 16, "progress": False}
    run = train({**cfg, "out": str(tmp_path / "run")})
    # Two rollout processes: the scene travels to them by its spec.
    tuned = dagger(run, tmp_path / "d1", starts=2, steps=6, every=2, epochs=1, pairs=8, progress=False, workers=2)
    states = list((run / "dagger").glob("states_*.npz"))
    assert len(states) == 1 and (tuned / "best.pt").is_file()


def test_the_planar_approximation_of_a_planar_mesh_is_its_plane():
    scene = Scene.load("builtin:coffee", 48)
    approx = MeshScene.from_planar(scene).planar_approximation()
    # The table seen straight down: the median depth is the plane's, so the plane comes back.
    np.testing.assert_allclose(approx.plane_normal, scene.plane_normal, atol=1e-12)
    assert abs(approx.plane_distance - scene.plane_distance) < 1e-6
    np.testing.assert_allclose(approx.K, scene.K)
    poses = np.asarray(scene.reference_pose) + np.random.default_rng(2).normal(0, [0.01, 0.01, 0.02, 0.03, 0.03, 0.1], (4, 6))
    np.testing.assert_array_equal(approx.render(poses), scene.render(poses))


def test_the_planar_approximation_puts_the_plane_at_the_median_depth():
    rgb, depth, K = step_capture()
    scene = MeshScene.from_rgbd("capture", rgb, depth, K)
    approx = scene.planar_approximation()
    seen = scene.render_rgbd(scene.reference_pose).depth
    ref = g.pose_to_matrix(scene.reference_pose)
    # The reference camera's optical axis meets the plane at the median depth it sees.
    point = ref[:3, 3] + np.nanmedian(seen) * ref[:3, 2]
    assert abs(approx.plane_normal @ point - approx.plane_distance) < 1e-9
    np.testing.assert_array_equal(approx.image, scene.image)


def test_a_texture_scaled_to_the_view_does_not_alias():
    # A one-texel checkerboard seen at a third of its size: each pixel centre lands on one texel's
    # centre, so point sampling shows pure black or white; area averaging shows each 3×3 block's
    # mean, 4/9 or 5/9 of white, as a camera integrating over its pixel would.
    h, w = 42, 42
    rgb = np.repeat((((np.indices((h, w)).sum(0) % 2) * 255).astype(np.uint8))[..., None], 3, -1)
    K = np.array([[40.0, 0, (w - 1) / 2], [0, 40.0, (h - 1) / 2], [0, 0, 1]])
    depth = np.ones((h, w))
    sharp = MeshScene.from_rgbd("c", rgb, depth, K, step=3).at_size(14)
    smooth = MeshScene.from_rgbd("c", rgb, depth, K, step=3, texture_scale=1 / 3).at_size(14)
    inner = (slice(2, -2), slice(2, -2))
    assert np.isin(smooth.image[inner], [113, 142]).all()
    assert np.isin(sharp.image[inner], [0, 255]).all()
    with pytest.raises(ValueError, match="texture_scale"):
        MeshScene.from_rgbd("c", rgb, depth, K, texture_scale=0.0)


def test_generate_planar_makes_the_homography_dataset_of_a_capture(tmp_path):
    from fusionservo.cli import main
    from fusionservo.data.dataset import load

    rgb, depth, K = step_capture()
    np.savez(tmp_path / "cap.npz", rgb=rgb, depth=depth, K=K)
    common = ["generate", "--scene", str(tmp_path / "cap.npz"), "--size", "32", "--n", "6", "--quiet", "--planar"]
    assert main([*common, "--out", str(tmp_path / "ds")]) == 0
    ds = load(tmp_path / "ds")
    mesh = MeshScene.load(str(tmp_path / "cap.npz"), 32)
    assert ds.meta["scene"] == f"planar:{tmp_path / 'cap.npz'}" and ds.meta["plane"] is not None
    np.testing.assert_array_equal(ds.scene().image, mesh.image)
    assert tuple(ds.scene().fill) == mesh.fill == (0, 0, 0)  # the mesh's background, kept by the rebuild
    np.testing.assert_array_equal(ds.images, mesh.planar_approximation().render(ds.poses))
    assert main(["generate", "--scene", "builtin:coffee", "--planar", "--quiet", "--out", str(tmp_path / "x")]) == 2
    # servo --planar servos in the same approximation.
    args = ["servo", "--scene", str(tmp_path / "cap.npz"), "--size", "32", "--controller", "pbvs", "--episodes", "1",
            "--max-steps", "5", "--no-mcap", "--quiet"]
    assert main([*args, "--planar", "--out", str(tmp_path / "sv")]) == 0
    summary = json.loads((tmp_path / "sv" / "summary.json").read_text())
    assert summary["scene"] == f"planar:{tmp_path / 'cap.npz'}"
