"""Seed 002's geometry in torch against independent references: the SE(3) exponential against the
Rust one, the warp of eqs. 2–4 against the scene engine's rendered depth of the next frame, and
the losses' values and gradients at and away from the true poses."""

import cv2
import numpy as np
import pytest
import torch
from scipy.ndimage import map_coordinates

from fusionservo import geometry as g
from fusionservo.data.demos import DemoSettings, camera_matrix, generate_demos
from fusionservo.se3.lie import inverse, se3_exp, se3_log, twist_of
from fusionservo.se3.network import PoseUNet, network_input
from fusionservo.se3.losses import autoencoder_loss, depth_loss, volume_box, volume_loss
from fusionservo.se3.warp import moved_points, pair_losses, project, sample, backproject


def test_the_exponential_matches_the_rust_one_at_every_angle():
    rng = np.random.default_rng(0)
    xi = rng.normal(0, 1, (64, 6))
    xi[:8, 3:] *= 1e-7  # below the Taylor switch
    xi[8:16, 3:] *= 1e-3 / np.linalg.norm(xi[8:16, 3:], axis=1, keepdims=True)  # at it
    xi[16:20, 3:] = 0
    xi[20:24, 3:] *= 3.0 / np.linalg.norm(xi[20:24, 3:], axis=1, keepdims=True)  # near π
    ours = se3_exp(torch.tensor(xi)).numpy()
    np.testing.assert_allclose(ours, g.se3_exp(xi), atol=1e-12)
    np.testing.assert_allclose((torch.tensor(ours) @ inverse(torch.tensor(ours))).numpy(), np.broadcast_to(np.eye(4), ours.shape), atol=1e-12)
    with pytest.raises(ValueError, match=r"twists must be \(\.\.\., 6\)"):
        se3_exp(torch.zeros(3, 5))


def test_the_exponential_has_finite_exact_gradients_at_zero_rotation():
    for scale in (0.0, 1e-5, 0.5):
        xi = torch.tensor([[0.1, -0.2, 0.3, scale, -scale, 0.5 * scale]], dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(se3_exp, (xi,), eps=1e-6, atol=1e-6)


def test_twist_of_a_translation_and_rotation_vector_is_the_log_of_that_pose():
    rng = np.random.default_rng(1)
    t, w = rng.normal(0, 1, (32, 3)), rng.normal(0, 1, (32, 3))
    w *= rng.uniform(0, 3.1, (32, 1)) / np.linalg.norm(w, axis=1, keepdims=True)  # the log's range: ‖ω‖ < π
    w[:4] *= 1e-7
    w[4:8] *= 3.0 / np.linalg.norm(w[4:8], axis=1, keepdims=True)
    pose = np.broadcast_to(np.eye(4), (32, 4, 4)).copy()
    pose[:, :3, :3], pose[:, :3, 3] = g.so3_exp(w), t
    xi = twist_of(torch.tensor(t), torch.tensor(w))
    np.testing.assert_allclose(xi.numpy(), g.se3_log(pose), atol=1e-10)
    np.testing.assert_allclose(se3_log(torch.tensor(pose)).numpy(), xi.numpy(), atol=1e-10)


def test_the_grid_pool_is_the_adaptive_average_pool():
    from fusionservo.se3.network import GridPool

    torch.manual_seed(0)
    for h, w in ((4, 9), (8, 16), (3, 6), (10, 23), (5, 5)):
        x = torch.rand(2, 3, h, w, dtype=torch.float64)
        np.testing.assert_allclose(GridPool((3, 6))(x).numpy(), torch.nn.AdaptiveAvgPool2d((3, 6))(x).numpy(), atol=1e-12)


def test_the_pose_head_turns_the_object_about_its_own_origin():
    torch.manual_seed(0)
    nets = {h: PoseUNet((32, 64), width=4, levels=2, hidden=8, head=h) for h in ("twist", "pose")}
    x = torch.rand(2, 4, 32, 64)
    with torch.no_grad():
        start = {h: n.eval()(x).xi for h, n in nets.items()}
        np.testing.assert_array_equal(start["twist"].numpy(), start["pose"].numpy())  # the same object 1 m ahead
        for n in nets.values():
            n.head[-1].bias[3] += 0.3  # the same step of the last layer's ω_x
        moved = {h: se3_exp(n(x).xi.double())[:, :3, 3] for h, n in nets.items()}
    np.testing.assert_allclose(moved["pose"].numpy(), [[0.0, 0.0, 1.0]] * 2, atol=1e-6)
    assert np.linalg.norm(moved["twist"].numpy() - [0.0, 0.0, 1.0], axis=1).min() > 0.1  # swung about the camera
    with pytest.raises(ValueError, match="head must be one of"):
        PoseUNet((32, 64), width=4, levels=2, head="quaternion")
    with pytest.raises(ValueError, match="rotation must be one of"):
        PoseUNet((32, 64), width=4, levels=2, head="twist", rotation="6d")


def test_the_6d_head_starts_where_the_pose_head_does_and_gives_its_pose():
    torch.manual_seed(0)
    nets = {r: PoseUNet((32, 64), width=4, levels=2, hidden=8, head="pose", rotation=r).eval() for r in ("vector", "6d")}
    x = torch.rand(2, 4, 32, 64)
    with torch.no_grad():
        out = {r: n(x) for r, n in nets.items()}
        np.testing.assert_allclose(out["6d"].g.numpy(), out["vector"].g.numpy(), atol=1e-7)  # the object 1 m ahead
        nets["6d"].head[-1].bias[3:9] = torch.tensor([0.0, 1.0, 0.0, -1.0, 0.0, 0.0])  # a quarter turn about z
        o = nets["6d"](x)
    np.testing.assert_allclose(o.g[:, :3, :3].numpy(), [g.so3_exp(np.array([0, 0, np.pi / 2]))] * 2, atol=1e-6)
    np.testing.assert_allclose(se3_exp(o.xi).numpy(), o.g.numpy(), atol=1e-6)  # xi is the log of the same pose


def test_the_anchored_head_starts_at_the_masks_depth_centroid(box_pair):
    frames, K = box_pair
    view, cTo = frames[0]
    depth = np.where(np.arange(view.depth.size).reshape(view.depth.shape) % 7 == 0, np.nan, view.depth)  # some lost
    mask = view.mask == 2
    v, u = np.nonzero(mask & np.isfinite(depth))
    # Independent reference: OpenCV's undistortPoints (no distortion) is K⁻¹ applied to the pixels.
    rays = cv2.undistortPoints(np.stack([u, v], 1).astype(np.float64)[:, None], K.numpy(), None)[:, 0]
    expected = (np.c_[rays, np.ones(len(u))] * depth[v, u][:, None]).mean(0)
    torch.manual_seed(0)
    net = PoseUNet(mask.shape, width=4, levels=2, hidden=8, head="anchored", inputs="rgbdm", K=K.numpy()).eval()
    x = network_input(torch.tensor(view.rgb)[None], torch.tensor(depth)[None], torch.tensor(mask)[None])
    with torch.no_grad():
        t = se3_exp(net(x).xi.double())[0, :3, 3].numpy()
    np.testing.assert_allclose(t, expected, atol=1e-4)
    assert np.linalg.norm(t - cTo[:3, 3]) < 0.05  # the visible surface's centroid is near the box's centre
    with pytest.raises(ValueError, match="needs the mask in the input"):
        PoseUNet((32, 64), width=4, levels=2, head="anchored", K=K.numpy())
    with pytest.raises(ValueError, match=r"input must be \(B, 5, H, W\)"):
        net(x[:, :4])


def test_the_object_window_is_the_masks_neighbourhood_resampled(box_pair):
    frames, K = box_pair
    view, _ = frames[0]
    depth = np.where(np.arange(view.depth.size).reshape(view.depth.shape) % 7 == 0, np.nan, view.depth)
    mask = view.mask == 2
    net = PoseUNet(mask.shape, width=4, levels=2, hidden=8, head="anchored", inputs="rgbdm", K=K.numpy(), crop=16)
    x = network_input(torch.tensor(view.rgb)[None], torch.tensor(depth)[None], torch.tensor(mask)[None])
    window, where = net.object_crop(x)
    v, u = np.nonzero(mask)
    known = mask & np.isfinite(depth)
    cz = depth[known].mean()
    half = np.sqrt(mask.sum())
    h, w = mask.shape
    np.testing.assert_allclose(where[0].numpy(), [(2 * u.mean() + 1) / w - 1, (2 * v.mean() + 1) / h - 1, cz], rtol=1e-5)
    # Independent reference: scipy's exact bilinear interpolation at the window's pixel centres, zero outside the image.
    grid = u.mean() + half * ((2 * np.arange(16) + 1) / 16 - 1), v.mean() + half * ((2 * np.arange(16) + 1) / 16 - 1)
    map_x, map_y = np.meshgrid(*grid)
    rel = np.where(np.isfinite(depth), depth - cz, 0.0)
    planes = [view.rgb[..., c] / 255.0 for c in range(3)] + [rel, mask.astype(float)]
    for c, plane in enumerate(planes):
        ref = map_coordinates(plane, [map_y, map_x], order=1, mode="grid-constant", cval=0.0)
        np.testing.assert_allclose(window[0, c].numpy(), ref, atol=5e-5)  # float32
    assert 0.2 < window[0, 4].mean() < 0.35  # a window 2·√area wide: the object fills about a quarter of it
    with pytest.raises(ValueError, match="crop must be 0 .* with inputs='rgbdm'"):
        PoseUNet((32, 64), width=4, levels=2, crop=16)
    with pytest.raises(ValueError, match="multiple of 8"):
        PoseUNet((32, 64), width=4, levels=2, head="anchored", inputs="rgbdm", K=K.numpy(), crop=12)


@pytest.fixture(scope="module")
def box_pair(tmp_path_factory):
    """Two consecutive frames of the flipping box, rendered exactly (no sensor model), with their
    ground-truth cTo."""
    d = generate_demos(tmp_path_factory.mktemp("se3") / "flip", "flip-box", DemoSettings(size=(96, 192), frames=180), progress=False)
    demo = d.demos[1]
    t = int(np.argmin(np.abs(np.asarray(demo.phase) - 1.5 / 8)))  # amid the first quarter roll: ≈ 0.1 rad per frame
    g_cw = np.linalg.inv(demo.g_wc)
    frames = []
    for k in (t, t + 1):
        view = d.scene(1, k).render_rgbd(demo.g_wc)
        cTo = g_cw @ np.asarray(demo.object_poses[k, 0])
        frames.append((view, cTo))
    return frames, torch.tensor(np.asarray(d.K))


def _tensors(frames):
    rgb = tuple(torch.tensor(v.rgb, dtype=torch.float64).permute(2, 0, 1)[None] / 255 for v, _ in frames)
    depth = tuple(torch.tensor(v.depth, dtype=torch.float64)[None] for v, _ in frames)
    mask = tuple(torch.tensor(v.mask == 2)[None] for v, _ in frames)
    poses = tuple(torch.tensor(p)[None] for _, p in frames)
    return rgb, depth, mask, poses


def test_the_corrected_warp_lands_each_object_pixel_on_the_same_point_of_the_next_frame(box_pair):
    frames, K = box_pair
    rgb, depth, mask, poses = _tensors(frames)
    X = backproject(torch.nan_to_num(depth[0]), K)
    uv, z1 = project(moved_points(X, poses[0], poses[1]), K)
    # The next frame's rendered depth at (u', v'), where all four neighbours show the box: the
    # same point of the box, so the same depth (the renderer intersects rays with its faces).
    inside = sample(mask[1][:, None].double(), uv)[0, 0] > 1 - 1e-9
    sel = mask[0][0] & inside & (z1[0] > 0)
    assert sel.sum() > 200
    seen = sample(torch.nan_to_num(depth[1])[:, None], uv)[0, 0]
    gap = (seen - z1[0])[sel]
    err = gap.abs()
    # Most land on the same point; the rest went behind the box's own nearer faces as it rolled
    # (seen nearer than the point), never in front of a surface.
    assert (err < 1e-3).float().mean() > 0.95 and err.median() < 1e-6, (err.median(), (err < 1e-3).float().mean())
    assert gap.max() < 1e-3
    # The warp as printed in eq. 3 (g_{o_t o_{t+1}}⁻¹·X with g_{o_t o_{t+1}} = g_t⁻¹·g_{t+1}) misses.
    printed = inverse(inverse(poses[0]) @ poses[1])
    Xp = torch.einsum("bij,bhwj->bhwi", printed[:, :3, :3], X) + printed[:, None, None, :3, 3]
    _, zp = project(Xp, K)
    assert (zp[0] - z1[0])[sel].abs().median() > 50 * err.median()


def test_photometric_and_depth_losses_are_least_at_the_true_poses(box_pair):
    frames, K = box_pair
    rgb, depth, mask, poses = _tensors(frames)
    true = pair_losses(rgb, depth, mask, poses, K)
    direction = torch.tensor([[0.01, -0.006, 0.004, 0.03, 0.02, -0.025]], dtype=torch.float64)
    last = true
    for step in (0.5, 1.0, 2.0):
        wrong = poses[1] @ se3_exp(step * direction)
        photo, consis = pair_losses(rgb, depth, mask, (poses[0], wrong), K)
        assert photo > last[0] and consis > last[1]
        last = (photo, consis)
    # At the truth what remains is the box's self-occlusion as it rolls (eq. 6 has no occlusion term).
    assert last[1] > 1.5 * true[1] and last[0] > 1.5 * true[0]


def test_the_losses_give_finite_gradients_with_missing_depth(box_pair):
    frames, K = box_pair
    rgb, depth, mask, poses = _tensors(frames)
    holes = tuple(torch.where(torch.rand_like(d, generator=None) < 0.2, torch.nan, d) for d in depth)
    xi = torch.zeros(1, 6, dtype=torch.float64, requires_grad=True)
    photo, consis = pair_losses(rgb, holes, mask, (poses[0], poses[1] @ se3_exp(xi)), K)
    (photo + consis).backward()
    assert torch.isfinite(xi.grad).all() and xi.grad.abs().sum() > 0


def test_the_volume_loss_is_zero_inside_the_box_and_quadratic_outside():
    lo, hi = torch.tensor([[0.0, -0.1, 0.5]]), torch.tensor([[0.2, 0.1, 0.7]])
    assert volume_loss(torch.tensor([[0.1, 0.0, 0.6]]), lo, hi) == 0
    assert volume_loss(torch.tensor([[0.1, 0.0, 0.5]]), lo, hi) == 0  # ζ_min belongs to the box (eq. 9)
    for d in (0.01, 0.05, 0.2):
        assert torch.isclose(volume_loss(torch.tensor([[0.2 + d, 0.0, 0.6]]), lo, hi), torch.tensor(d**2))
        assert torch.isclose(volume_loss(torch.tensor([[0.1, -0.1 - d, 0.7 + d]]), lo, hi), torch.tensor(2 * d**2))


def test_the_volume_box_encloses_the_masks_point_cloud_with_its_margin():
    K = torch.tensor(camera_matrix((20, 40)))
    depth = torch.full((1, 20, 40), 1.0)
    depth[0, 5:10, 10:20] = 0.8
    mask = torch.zeros(1, 20, 40, dtype=torch.bool)
    mask[0, 5:10, 10:20] = True
    depth[0, 5, 10] = torch.nan  # unknown depth does not widen the box
    lo, hi = volume_box(depth, mask, K, margin=0.01)
    X = backproject(depth, K)[0][mask[0] & torch.isfinite(depth[0])]
    torch.testing.assert_close(lo[0], X.amin(0) - 0.01)
    torch.testing.assert_close(hi[0], X.amax(0) + 0.01)
    with pytest.raises(ValueError, match=r"frames \[0\] have no mask pixel with known depth"):
        volume_box(torch.full((1, 20, 40), torch.nan), mask, K)


def test_the_reconstruction_losses_skip_missing_depth():
    depth = torch.tensor([[[1.0, torch.nan], [2.0, 3.0]]])
    d_hat = torch.tensor([[[1.5, 9.0], [2.0, 2.0]]], requires_grad=True)
    loss = depth_loss(depth, d_hat)
    assert torch.isclose(loss, torch.tensor((0.25 + 0 + 1.0) / 3))
    loss.backward()
    assert torch.isfinite(d_hat.grad).all() and d_hat.grad[0, 0, 1] == 0
    assert autoencoder_loss(torch.ones(1, 3, 2, 2), torch.zeros(1, 3, 2, 2)) == 1


def box_pairs(tmp_path, frames: int, every: int):
    """Every ``every``-th consecutive pair of the first demonstration of a small flipping box:
    ``rgb``, ``depth``, ``mask`` (the box) as ``(B, 2, …)`` tensors, and ``K``."""
    d = generate_demos(tmp_path / "box", "flip-box", DemoSettings(size=(32, 64), frames=frames), progress=False)
    demo = d.demos[0]
    ts = np.arange(0, len(demo.phase) - 1, every)
    pairs = lambda a: torch.tensor(np.stack([np.asarray(a)[ts], np.asarray(a)[ts + 1]], 1))  # noqa: E731
    return pairs(demo.left), pairs(demo.depth), pairs(demo.mask) == 2, torch.tensor(d.K)


def test_a_short_siamese_training_lowers_the_loss_and_repeats_exactly(tmp_path):
    from fusionservo.se3.network import PoseUNet
    from fusionservo.se3.objective import siamese_loss

    rgb, depth, mask, K = box_pairs(tmp_path, frames=30, every=2)

    def run() -> list[float]:
        torch.manual_seed(0)
        model = PoseUNet((32, 64), width=4, levels=2, hidden=32)
        opt = torch.optim.Adam(model.parameters(), 3e-3)
        history = []
        for _ in range(15):
            loss, parts = siamese_loss(model, rgb, depth, mask, K)
            opt.zero_grad()
            loss.backward()
            opt.step()
            history.append(parts["total"])
            assert all(np.isfinite(v) for v in parts.values()) and all(torch.isfinite(p).all() for p in model.parameters())
        return history

    first = run()
    assert np.mean(first[-5:]) < 0.5 * first[0]
    assert run() == first  # deterministic on the CPU
    with pytest.raises(ValueError, match=r"a batch of pairs is rgb \(B, 2, H, W, 3\)"):
        siamese_loss(PoseUNet((32, 64), width=4, levels=2), rgb[:, 0], depth, mask, K)
    with pytest.raises(ValueError, match="must be divisible by 2"):
        PoseUNet((30, 64), levels=2)


def test_the_sensor_depth_warp_uses_the_measured_depth_and_not_the_decoder(tmp_path):
    from fusionservo.se3.network import PoseUNet, network_input
    from fusionservo.se3.objective import siamese_loss

    rgb, depth, mask, K = box_pairs(tmp_path, frames=20, every=3)
    torch.manual_seed(1)
    model = PoseUNet((32, 64), width=4, levels=2, hidden=8)
    with torch.no_grad():
        for p in model.head[-1].parameters():
            p.add_(0.05 * torch.randn_like(p))  # poses that differ between the frames
        _, parts = siamese_loss(model, rgb, depth, mask, K, warp_depth="sensor")
        poses = tuple(se3_exp(model(network_input(rgb[:, i], depth[:, i])).xi) for i in (0, 1))
    images = tuple(rgb[:, i].permute(0, 3, 1, 2).float() / 255 for i in (0, 1))
    photo, consis = pair_losses(images, (depth[:, 0].float(), depth[:, 1].float()), (mask[:, 0], mask[:, 1]), poses, K.float())
    assert parts["photo"] == pytest.approx(float(photo), rel=1e-6) and parts["consis"] == pytest.approx(float(consis), rel=1e-6)
    with pytest.raises(ValueError, match="warp_depth must be one of"):
        siamese_loss(model, rgb, depth, mask, K, warp_depth="true")


def test_the_logarithm_inverts_the_exponential_and_matches_the_rust_one():
    from fusionservo.se3.lie import se3_log

    rng = np.random.default_rng(3)
    xi = rng.normal(0, 1, (60, 6))
    angles = np.r_[np.full(10, 1e-8), np.full(10, 1e-4), rng.uniform(0.01, 3.0, 30), np.pi - np.logspace(-5, -1.5, 10)]
    xi[:, 3:] *= (angles / np.linalg.norm(xi[:, 3:], axis=1))[:, None]
    T = g.se3_exp(xi)
    ours = se3_log(torch.tensor(T)).numpy()
    np.testing.assert_allclose(ours, g.se3_log(T), atol=1e-7)
    np.testing.assert_allclose(ours, xi, atol=1e-7)
    x = torch.tensor(xi[20:25], requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: se3_log(se3_exp(t)), (x,), eps=1e-6, atol=1e-5)


def test_the_exported_logarithm_takes_the_axis_near_pi(tmp_path):
    import onnxruntime as ort

    from fusionservo.se3.lie import se3_log

    class Log(torch.nn.Module):
        def forward(self, T):
            return se3_log(T)

    rng = np.random.default_rng(3)
    xi = rng.normal(0, 1, (12, 6))
    angles = np.r_[rng.uniform(0.01, 3.0, 6), np.pi - np.logspace(-5, -2.5, 6)]
    xi[:, 3:] *= (angles / np.linalg.norm(xi[:, 3:], axis=1))[:, None]
    T = g.se3_exp(xi).astype(np.float32)
    # Traced away from π, as an export of the 6-D head is: the graph must hold the branch near π too.
    torch.onnx.export(Log(), (torch.tensor(T[:6]),), str(tmp_path / "log.onnx"), input_names=["T"], output_names=["xi"],
                      dynamic_axes={"T": {0: "n"}}, opset_version=17, dynamo=False)
    got = ort.InferenceSession(str(tmp_path / "log.onnx"), providers=["CPUExecutionProvider"]).run(None, {"T": T})[0]
    np.testing.assert_allclose(got, xi, atol=2e-3)


def test_the_6d_rotation_is_gram_schmidt_of_two_columns():
    from scipy.spatial.transform import Rotation

    from fusionservo.se3.lie import rotation_6d

    R = Rotation.random(32, random_state=5).as_matrix()
    cols = np.concatenate([R[:, :, 0], R[:, :, 1]], 1)
    np.testing.assert_allclose(rotation_6d(torch.tensor(cols)).numpy(), R, atol=1e-12)
    # Any two independent vectors: the scaled, skewed columns give the same rotation back.
    skewed = np.concatenate([3.0 * R[:, :, 0], 0.5 * R[:, :, 1] + 2.0 * R[:, :, 0]], 1)
    np.testing.assert_allclose(rotation_6d(torch.tensor(skewed)).numpy(), R, atol=1e-12)
    with pytest.raises(ValueError, match=r"\(\.\.\., 6\)"):
        rotation_6d(torch.zeros(2, 3))


def test_the_pose_regression_weighs_a_rotation_error_by_its_chord():
    from fusionservo.se3.objective import pose_regression

    theta, w = 0.2, 0.7
    target = torch.eye(4, dtype=torch.float64).expand(3, 4, 4)
    turned = se3_exp(torch.tensor([[0.0, 0.0, 0.0, 0.0, theta, 0.0]] * 3, dtype=torch.float64))
    moved = target.clone()
    moved[:, :3, 3] = torch.tensor([0.03, 0.0, -0.04], dtype=torch.float64)
    assert float(pose_regression(turned, target, w, 30.0)) == pytest.approx(w * 8 * np.sin(theta / 2) ** 2, rel=1e-12)
    assert float(pose_regression(moved, target, w, 30.0)) == pytest.approx(30 * 0.05**2, rel=1e-12)


def test_the_benchmark_loss_is_zero_for_the_true_camera_frame_pose():
    from fusionservo.se3.losses import bench_loss

    rng = np.random.default_rng(4)
    g_wc = g.se3_exp(rng.normal(0, 0.5, (5, 6)))
    cTo = g.se3_exp(rng.normal(0, 0.5, (5, 6)))
    xi_c, xi_w = g.se3_log(cTo), g.se3_log(g_wc @ cTo)
    assert bench_loss(torch.tensor(g_wc), se3_exp(torch.tensor(xi_c)), torch.tensor(xi_w)) < 1e-20
    off = torch.tensor(xi_c) + torch.tensor([0.01, 0, 0, 0, 0, 0], dtype=torch.float64)
    assert bench_loss(torch.tensor(g_wc), se3_exp(off), torch.tensor(xi_w)) > 1e-6
