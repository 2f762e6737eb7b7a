"""The pair-by-pair motions and their accumulation (Table I's first row and ``init="motion"``):
the masked losses against the dense warp, a solved motion against the rendered truth, the pose
graph and the object-centred origin against synthetic cases with known answers."""

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from fusionservo import geometry as g
from fusionservo.data.demos import DemoSettings, generate_demos
from fusionservo.se3.lie import se3_exp
from fusionservo.se3.relative_motion import (accumulated_poses, centred_origin, mask_points, masked_pair_losses, motion_poses,
                                             pair_motions, point_cloud_loss, pose_graph)
from fusionservo.se3.warp import pair_losses


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    """The first demonstration of a small flipping box: frames, ``K`` and the true ``cTo``."""
    d = generate_demos(tmp_path_factory.mktemp("rm") / "d", "flip-box", DemoSettings(size=(64, 144), frames=600), progress=False)
    demo = d.demos[0]
    rgb, depth, mask = np.asarray(demo.left), np.asarray(demo.depth), np.asarray(demo.mask) == 2
    true = np.linalg.inv(demo.g_wc) @ np.asarray(demo.object_poses)[:, 0]
    return rgb, depth, mask, d.K, true, demo.g_wc


def _angle(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    return np.linalg.norm(g.so3_log(np.swapaxes(A[..., :3, :3], -1, -2) @ B[..., :3, :3]), axis=-1)


def test_the_masked_losses_are_the_dense_warps_numbers(box):
    rgb, depth, mask, K, _, _ = box
    t = np.arange(3, 15)
    im = [torch.tensor(rgb[s]).permute(0, 3, 1, 2).float() / 255 for s in (t, t + 1)]
    dp = [torch.tensor(depth[s]).float() for s in (t, t + 1)]
    mk = [torch.tensor(mask[s]) for s in (t, t + 1)]
    M = se3_exp(torch.tensor([[0.004, -0.003, 0.002, 0.02, 0.03, -0.01]]).repeat(len(t), 1))
    Kt = torch.tensor(K, dtype=torch.float32)
    dense = pair_losses(tuple(im), tuple(dp), tuple(mk), (torch.eye(4).expand(len(t), 4, 4), M), Kt)
    masked = masked_pair_losses(im, dp, mk, M, Kt)
    for a, b in zip(dense, masked):
        assert float(b) == pytest.approx(float(a), rel=1e-5)


def test_a_solved_pair_motion_is_close_to_the_rendered_one(box):
    rgb, depth, mask, K, true, _ = box
    s = slice(30, 43)  # in the first turn: 0.01–0.12 rad between frames
    M = pair_motions(rgb[s], depth[s], mask[s], K, steps=200)
    truth = true[s][1:] @ np.linalg.inv(true[s][:-1])
    moved = np.linalg.norm(g.so3_log(truth[:, :3, :3]), axis=1)
    assert moved.mean() > 0.05  # the box does turn between these frames
    assert _angle(truth, M).mean() < 0.8 * moved.mean()  # the identity start errs by all of it (64×144 renders: coarse)
    gap = pair_motions(rgb[s], depth[s], mask[s], K, gap=3, init=truth[2:] @ truth[1:-1] @ truth[:-2], steps=50)
    assert gap.shape == (len(truth) - 2, 4, 4)
    with pytest.raises(ValueError, match="init must be"):
        pair_motions(rgb[s], depth[s], mask[s], K, gap=3, init=truth)
    with pytest.raises(ValueError, match="more than gap"):
        pair_motions(rgb[:1], depth[:1], mask[:1], K)


def test_the_point_cloud_loss_is_the_chamfer_distance_and_zero_at_the_truth():
    rng = np.random.default_rng(4)
    X0 = rng.normal([0, 0, 0.6], 0.05, (2, 40, 3))
    M = g.se3_exp(np.array([[0.01, 0.0, 0.02, 0.1, 0.05, 0.0], [0.0, -0.01, 0.0, 0.0, 0.0, 0.2]]))
    X1 = np.einsum("bij,bpj->bpi", M[:, :3, :3], X0) + M[:, None, :3, 3]
    valid = np.ones((2, 40), bool)
    valid[1, 30:] = False  # padding, as mask_points leaves it
    cloud = lambda X: (torch.tensor(np.where(valid[..., None], X, 0.0)), None, torch.tensor(valid))  # noqa: E731
    points = (cloud(X0), cloud(X1))
    assert float(point_cloud_loss(points, torch.tensor(M))) < 1e-12
    off = M @ g.se3_exp(np.array([0.005, 0, 0, 0, 0.05, 0]))
    Y = np.einsum("bij,bpj->bpi", off[:, :3, :3], X0) + off[:, None, :3, 3]
    chamfer = []
    for b in range(2):  # scipy's nearest neighbours, both ways, over the real points only
        y, x = Y[b][valid[b]], X1[b][valid[b]]
        chamfer.append(cKDTree(x).query(y)[0].mean() + cKDTree(y).query(x)[0].mean())
    assert float(point_cloud_loss(points, torch.tensor(off))) == pytest.approx(np.mean(chamfer), rel=1e-9)


def test_a_point_cloud_pair_motion_lowers_its_loss_and_turns_toward_the_rendered_one(box):
    rgb, depth, mask, K, true, _ = box
    s = slice(30, 43)
    M = pair_motions(rgb[s], depth[s], mask[s], K, steps=200, loss="point-cloud")
    truth = true[s][1:] @ np.linalg.inv(true[s][:-1])
    ident = np.broadcast_to(np.eye(4), truth.shape)
    clouds = [mask_points(torch.tensor(depth[s][k]).float(), torch.tensor(mask[s][k]), torch.tensor(K).float()) for k in (slice(0, -1), slice(1, None))]
    at = lambda m: float(point_cloud_loss(clouds, torch.tensor(m).float()))  # noqa: E731
    # The partial clouds' Chamfer minimum is not the truth (at 64×144 the identity scores better),
    # yet the solve lowers it below both and still turns part of the way toward the truth.
    assert at(M) < min(at(truth), at(ident))
    assert _angle(truth, M).mean() < 0.9 * _angle(truth, ident).mean()
    with pytest.raises(ValueError, match="loss must be one of"):
        pair_motions(rgb[s], depth[s], mask[s], K, loss="chamfer")


def test_the_motion_poses_track_the_flip_where_one_constant_pose_cannot(box):
    rgb, depth, mask, K, true, g_wc = box
    s = slice(20, 70)  # the first flip, through about π
    poses = motion_poses(rgb[s], depth[s], mask[s], K, g_wc, gaps=(1, 4), steps=150)
    err = _angle(true[s], poses)
    assert np.sqrt((err**2).mean()) < 0.3 * np.sqrt((_angle(true[s], true[s][:1]) ** 2).mean())
    with pytest.raises(ValueError, match="gaps must rise from 1"):
        motion_poses(rgb, depth, mask, K, g_wc, gaps=(2, 4))


def test_known_end_poses_fix_both_ends_and_cut_the_drift(box):
    rgb, depth, mask, K, true, g_wc = box
    s = slice(20, 70)
    free = motion_poses(rgb[s], depth[s], mask[s], K, g_wc, gaps=(1, 4), steps=150)
    held = motion_poses(rgb[s], depth[s], mask[s], K, g_wc, gaps=(1, 4), steps=150, ends=(true[s][0], true[s][-1]))
    np.testing.assert_allclose(held[0], true[s][0], atol=1e-12)  # the chain starts at the known first pose
    assert _angle(held[-1], true[s][-1]) < 1e-3 and np.linalg.norm(held[-1, :3, 3] - true[s][-1, :3, 3]) < 1e-3
    rms = lambda p: np.sqrt((_angle(true[s], p) ** 2).mean())  # noqa: E731
    assert rms(held) < rms(free)


def test_the_huber_weights_outvote_one_failed_pair():
    rng = np.random.default_rng(3)
    n = 60
    true = accumulated_poses(g.se3_exp(np.concatenate([rng.normal(0, 0.003, (n - 1, 3)), rng.normal(0.03, 0.005, (n - 1, 3))], 1)),
                             np.eye(4))
    edges = [(k, true[k:] @ np.linalg.inv(true[:-k])) for k in (1, 2, 4, 8)]
    edges[0][1][30] = edges[0][1][30] @ g.se3_exp(np.array([0.02, 0, 0, 0.3, 0, 0]))  # one pair 2 cm and 0.3 rad off
    chain = accumulated_poses(edges[0][1], true[0])
    plain, robust = (pose_graph(chain, edges, np.zeros(3), huber=h) for h in (None, 1.0))
    rms = lambda p: np.sqrt((_angle(true, p) ** 2).mean())  # noqa: E731
    assert rms(robust) < 0.1 * rms(plain) and rms(robust) < 5e-3


def test_an_edge_with_its_own_sigma_outweighs_the_others():
    rng = np.random.default_rng(2)
    true = accumulated_poses(g.se3_exp(rng.normal(0, 0.02, (29, 6))), np.eye(4))
    drifted = [(1, (true[1:] @ np.linalg.inv(true[:-1])) @ g.se3_exp(np.array([0, 0, 0, 0, 0, 0.01])))]  # every step 0.01 rad off
    chain = accumulated_poses(drifted[0][1], true[0])
    end = (29, (true[-1] @ np.linalg.inv(true[0]))[None], (1e-5, 1e-5))
    refined = pose_graph(chain, drifted + [end], np.zeros(3))
    assert _angle(refined[-1], true[-1]) < 1e-3 < _angle(chain[-1], true[-1])


def test_accumulated_poses_compose_and_stay_rotations():
    rng = np.random.default_rng(0)
    M = g.se3_exp(rng.normal(0, 0.05, (500, 6)))
    first = g.se3_exp(rng.normal(0, 0.5, 6))
    P = accumulated_poses(M, first)
    np.testing.assert_allclose(P[3], M[2] @ M[1] @ M[0] @ first, atol=1e-12)
    np.testing.assert_allclose(np.swapaxes(P[:, :3, :3], 1, 2) @ P[:, :3, :3], np.broadcast_to(np.eye(3), (501, 3, 3)), atol=1e-12)


def test_the_pose_graph_undoes_the_drift_of_a_noisy_chain():
    rng = np.random.default_rng(1)
    n = 120
    steps = g.se3_exp(np.concatenate([rng.normal(0, 0.003, (n - 1, 3)), rng.normal(0.03, 0.005, (n - 1, 3))], 1))
    true = accumulated_poses(steps, g.se3_exp(np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])))
    noise = lambda m: m @ g.se3_exp(np.concatenate([rng.normal(0, 0.002, (len(m), 3)), rng.normal(0, 0.01, (len(m), 3))], 1))  # noqa: E731
    edges = [(k, noise(true[k:] @ np.linalg.inv(true[:-k]))) for k in (1, 2, 4, 8)]
    chain = accumulated_poses(edges[0][1], true[0])
    refined = pose_graph(chain, edges, true[:, :3, 3].mean(0))
    assert np.sqrt((_angle(true, refined) ** 2).mean()) < 0.6 * np.sqrt((_angle(true, chain) ** 2).mean())
    exact = [(k, true[k:] @ np.linalg.inv(true[:-k])) for k in (1, 2, 4, 8)]
    np.testing.assert_allclose(pose_graph(chain, exact, true[:, :3, 3].mean(0)), true, atol=1e-5)


def test_the_origin_is_the_point_the_visible_centroids_circle():
    # A cube's visible faces from a fixed camera: the centroid of the mask's points is off the
    # centre toward the camera; as the cube turns, those offsets average out in its own frame.
    K = np.array([[200.0, 0, 63.5], [0, 200.0, 63.5], [0, 0, 1]])
    centre = np.array([0.01, -0.02, 0.0])  # in the object frame used by the poses below
    angles = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    poses = np.stack([g.se3_exp(np.array([0, 0, 0.8, a, 0, 0])) for a in angles])
    poses[:, :3, 3] = np.array([0, 0, 0.8]) - poses[:, :3, :3] @ centre  # the object centre sits 0.8 m ahead
    depth = np.full((24, 128, 128), np.nan)
    mask = np.zeros((24, 128, 128), bool)
    for k, T in enumerate(poses):
        c = T[:3, :3] @ centre + T[:3, 3]
        p = c - np.array([0, 0, 0.02])  # the side that faces the camera, whatever the turn
        u, v = (K @ p)[:2] / p[2]
        depth[k, int(round(v)), int(round(u))] = p[2]
        mask[k, int(round(v)), int(round(u))] = True
    np.testing.assert_allclose(centred_origin(poses, depth, mask, K), centre, atol=3e-3)
    with pytest.raises(ValueError, match="never seen"):
        centred_origin(poses, depth, np.zeros_like(mask), K)
