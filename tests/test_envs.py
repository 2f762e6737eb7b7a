"""The Gymnasium environments against the servo loop they wrap: check_env, seeds, the loop's own
trajectory, rewards from the images and poses, stops, bad actions, and the vectorized form
against SyncVectorEnv over single environments."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import fusionservo.envs  # noqa: F401  (registers the id)
from fusionservo import geometry as g
from fusionservo.data.scene import Scene
from fusionservo.envs import ENV_ID, ServoEnv, ServoVectorEnv
from fusionservo.envs.batch import EpisodeBatch
from fusionservo.loop.servo import LoopSettings, run_episodes, start_poses

SIZE = 32


@pytest.fixture(scope="module")
def scene():
    return Scene.load("builtin:coffee", SIZE)


def test_check_env_passes_and_the_id_is_registered(scene):
    env = gym.make(ENV_ID, scene=scene, size=SIZE)
    assert isinstance(env.unwrapped, ServoEnv)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs["current"].shape == (SIZE, SIZE, 3) and obs["desired"].dtype == np.uint8
    np.testing.assert_array_equal(obs["desired"], scene.render(scene.reference_pose))
    assert env.action_space.high.tolist() == [1.0] * 3 + [math.pi / 2] * 3


def _rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [(obs["current"].copy(), info["camera_pose"].copy())]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs["current"].copy(), info["camera_pose"].copy(), r, term, trunc))
    return out


def test_seeds_reproduce_episodes_bit_for_bit(scene):
    actions = np.random.default_rng(0).uniform(-0.02, 0.02, (6, 6))
    a, b = (_rollout(ServoEnv(scene=scene), 7, actions) for _ in range(2))
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)
    c = _rollout(ServoEnv(scene=scene), 8, actions)
    assert not np.array_equal(a[0][1], c[0][1])


@pytest.mark.parametrize("robot", ["ur5", "free"])
def test_stepping_the_loops_commands_retraces_the_loops_episode(scene, robot):
    start = scene.reference_pose + np.array([0.01, -0.008, 0.01, 0.02, -0.01, 0.03])
    settings = LoopSettings(robot=robot, max_steps=15)
    (episode,) = run_episodes(scene, "pbvs", start, lam=0.5, settings=settings)
    env = ServoEnv(scene=scene, settings=settings)
    obs, info = env.reset(options={"start": start})
    np.testing.assert_array_equal(info["camera_pose"], episode.poses[0])
    for k, twist in enumerate(episode.commanded_twist[1:], 1):
        obs, r, term, trunc, info = env.step(twist)
        np.testing.assert_array_equal(info["camera_pose"], episode.poses[k])
        assert info["pixel_mse"] == episode.pixel_mse[k]
    np.testing.assert_array_equal(obs["current"], episode.final_image)
    assert trunc and not term and info["stop_reason"] == "max_steps"


@pytest.mark.parametrize("reward", ["pose", "pixel"])
def test_rewards_are_the_decrease_of_the_documented_error(scene, reward):
    env = ServoEnv(scene=scene, reward=reward, settings=LoopSettings(robot="free", max_steps=50))
    obs, info = env.reset(seed=3)

    def error(obs, info):
        if reward == "pose":
            return info["translation_error"] / 0.01 + info["rotation_error"] / math.radians(1)
        mse = np.mean((obs["current"].astype(float) - obs["desired"].astype(float)) ** 2)
        assert mse == pytest.approx(info["pixel_mse"], rel=1e-12)
        return math.sqrt(mse)

    e0, total = error(obs, info), 0.0
    desired = g.pose_to_matrix(scene.reference_pose)
    for _ in range(10):
        twist = g.pbvs_velocity(info["camera_pose"], desired, 1.0)
        obs, r, term, trunc, info = env.step(twist)
        total += r
    assert total == pytest.approx(e0 - error(obs, info), abs=1e-9)
    assert total > 0  # PBVS brings the camera closer


def test_convergence_terminates_and_the_budget_truncates(scene):
    env = ServoEnv(scene=scene, tolerance="success", settings=LoopSettings(robot="free", max_steps=3))
    near = scene.reference_pose + np.array([0.002, 0, 0, 0, 0, 0])
    creep = np.full(6, 1e-4)  # above the loop's own convergence threshold on the twist (1e-5)
    env.reset(options={"start": near})
    _, _, term, trunc, info = env.step(creep)
    assert term and not trunc and info["stop_reason"] == "converged"
    env = ServoEnv(scene=scene, tolerance="strict", settings=LoopSettings(robot="free", max_steps=3))
    env.reset(options={"start": near})
    results = [env.step(creep)[2:4] for _ in range(3)]
    assert results == [(False, False), (False, False), (False, True)]


def test_bad_actions_are_rejected_and_move_nothing(scene):
    env = ServoEnv(scene=scene)
    obs, info = env.reset(seed=1)
    for bad, match in [(np.array([0, np.nan, 0, 0, 0, 0]), "not finite"), (np.full(6, 101.0), "exceeds"),
                       (np.zeros(5), r"shape \(6,\)"), (np.zeros((1, 6)), r"shape \(6,\)"), (["a"] * 6, "dtype")]:
        with pytest.raises(ValueError, match=match):
            env.step(bad)
    _, _, _, _, after = env.step(np.zeros(6))
    np.testing.assert_array_equal(after["camera_pose"], info["camera_pose"])  # nothing moved before
    assert after["step"] == 1
    with pytest.raises(ValueError, match="reward must be one of"):
        ServoEnv(scene=scene, reward="nope")
    with pytest.raises(ValueError, match="tolerance must be"):
        ServoEnv(scene=scene, tolerance="loose")


def test_vector_env_matches_sync_vector_env_with_autoreset(scene):
    kw = {"scene": scene, "settings": LoopSettings(max_steps=4)}
    vec = ServoVectorEnv(3, **kw)
    sync = gym.vector.SyncVectorEnv([lambda: ServoEnv(**kw) for _ in range(3)])
    assert vec.observation_space == sync.observation_space and vec.action_space == sync.action_space
    ov, iv = vec.reset(seed=11)
    os_, is_ = sync.reset(seed=11)
    np.testing.assert_array_equal(ov["current"], os_["current"])
    actions = np.random.default_rng(1).uniform(-0.01, 0.01, (10, 3, 6))
    truncations = np.zeros(3, int)
    for a in actions:
        ov, rv, tv, uv, iv = vec.step(a)
        truncations += uv
        os_, rs, ts, us, is_ = sync.step(a)
        np.testing.assert_array_equal(ov["current"], os_["current"])
        np.testing.assert_array_equal(ov["desired"], os_["desired"])
        np.testing.assert_array_equal(rv, rs)
        np.testing.assert_array_equal(tv, ts)
        np.testing.assert_array_equal(uv, us)
        # Every value both give (SyncVectorEnv's infos of a reset step lack the stop keys).
        for key in iv.keys() & is_.keys():
            np.testing.assert_array_equal(iv[key], is_[key], err_msg=key)
    # Budget 4: truncated at steps 4 and 9, reset by steps 5 and 10 (next-step autoreset).
    assert truncations.tolist() == [2, 2, 2]
    # The desired views are one read-only array for every call; the current views a new one each.
    again = vec.step(actions[0])[0]
    assert again["desired"] is ov["desired"] and not ov["desired"].flags.writeable
    assert again["current"] is not ov["current"] and again["current"].flags.writeable
    with pytest.raises(ValueError, match=r"shape \(3, 6\)"):
        vec.step(np.zeros((2, 6)))
    with pytest.raises(ValueError, match="action 2 rejected"):
        vec.step(np.array([[0.0] * 6, [0.0] * 6, [np.inf] + [0.0] * 5]))


@pytest.mark.parametrize("spread", ["dataset", "wide", "large"])
def test_starts_are_the_start_samplers_draws(scene, spread):
    # draw_start skips start_poses' per-call checks; its poses must stay start_poses' bit for bit.
    episodes = EpisodeBatch(1, scene=scene, spread=spread)
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    for _ in range(40):
        seed = int(b.integers(2 ** 63))
        np.testing.assert_array_equal(episodes.draw_start(a), g.pose_to_matrix(start_poses(scene, 1, seed, spread))[0])
