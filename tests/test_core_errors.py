"""Bad input to every public function of ``fusionservo._core`` raises ``ValueError``, never a
``PanicException`` or a ``TypeError``: wrong shapes, wrong dtypes (arrays), wrong lengths, wrong
dict keys, negative counts. Each function also has one good call, so a case that raises for
another reason cannot pass unnoticed.

Scalars of the wrong Python type (a ``str`` for a float, say) still raise ``TypeError``, as Python
builtins do: the package passes ``float()`` / ``int()`` / ``str()`` values, so only arrays, lists,
dicts and counts are converted in the bindings.
"""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fusionservo import _core

REF = np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.7], [0, 0, 0, 1]])  # 0.7 m up, looking down


def scene_parts(side: int, focal: float) -> dict:
    """The six parts of a tiny planar scene: ``side``² noise, pinhole of ``focal`` px, camera at REF."""
    k = np.array([[focal, 0.0, (side - 1) / 2], [0.0, focal, (side - 1) / 2], [0.0, 0.0, 1.0]])
    image = np.random.default_rng(0).integers(0, 256, (side, side, 3), dtype=np.uint8)
    return {"image": image, "k": k, "reference_pose": REF, "normal_world": np.array([0.0, 0.0, 1.0]),
            "distance_world": 0.0, "fill": np.array([9, 9, 9], np.uint8)}


#: A unit quad at z = 1 m (positions, texcoords, triangles, texture) and a camera looking at it.
QUAD = (np.array([[-1.0, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]]), np.zeros((4, 2)),
        np.array([[0, 1, 2], [0, 2, 3]], np.uint32), np.full((2, 2, 3), 7, np.uint8))
LOOK_AT_QUAD = np.eye(4)
LOOKING_AWAY = np.diag([1.0, -1.0, -1.0, 1.0])  # turned about x: the quad is behind the camera


def _quad():
    return _core.Mesh(*QUAD)


def _mesh_scene():
    return _core.MeshScene([(_quad(), np.eye(4), 1)], [0, 0, 0], 0.01)


H = W = 32
SCENE = scene_parts(H, 30.0)
K, IMAGE = SCENE["k"], SCENE["image"]
START = REF.copy()
START[:3, 3] += (0.01, -0.01, 0.02)
POSE6 = np.array([[0.0, 0.0, 0.7, np.pi, 0.0, 0.0]])
TWIST = np.array([[0.1, 0.0, 0.0, 0.0, 0.0, 0.2]])
ROT = np.eye(3).reshape(1, 9)
T16 = REF.reshape(1, 16)
ONE = np.ones((1, 1))
GRAY = IMAGE[..., 0].copy()
PTS = np.array([[0.1, 0.2, 0.0, -0.1, 0.2, 0.3, -0.2, 0.1]])
FREE = {"robot": "free", "max_steps": 3}
METRICS = {"stop_reason": "converged", "steps": 10, "final_translation_error_m": 1e-4, "final_rotation_error_rad": 1e-4,
           "final_pixel_mse": 1.0, "steps_to_1cm_1deg": 3, "steps_to_1mm_01deg": 5, "sign_changes": [0, 1, 0, 0, 0, 0],
           "total_variation": [0.1] * 6, "success": True, "strict_success": True}


def _planar():
    return _core.Scene(IMAGE, K, REF, np.array([0.0, 0.0, 1.0]), 0.0, np.zeros(3, np.uint8))


#: Two flange poses the UR5 reaches (its forward kinematics at two nearby joint vectors).
REACH = _core.ur5_forward(np.array([[0.0, -1.2, 1.5, -1.8, -1.57, 0.0], [0.01, -1.2, 1.5, -1.8, -1.57, 0.0]])).reshape(2, 16)


def _policy(current, desired):
    return np.zeros(6)


#: name → (one good call, bad calls that must raise ValueError).
CASES = {
    "euler_to_matrix": (lambda f: f(np.zeros((2, 3))),
                        [lambda f: f(np.zeros((2, 4))), lambda f: f(np.zeros((2, 3), np.float32)), lambda f: f(np.zeros(3)),
                         lambda f: f([[0.0, 0.0, 0.0]]), lambda f: f(np.asfortranarray([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]]))]),
    "matrix_to_euler": (lambda f: f(ROT), [lambda f: f(np.ones((1, 8))), lambda f: f(ROT.astype(np.int64)), lambda f: f(2 * ROT)]),
    "pose_to_matrix": (lambda f: f(POSE6), [lambda f: f(np.ones((1, 5))), lambda f: f(POSE6.astype(np.float32))]),
    "matrix_to_pose": (lambda f: f(T16), [lambda f: f(np.ones((1, 12))), lambda f: f(T16.astype(np.int32))]),
    "so3_exp": (lambda f: f(np.zeros((1, 3))), [lambda f: f(np.zeros((1, 2))), lambda f: f(np.zeros((1, 3), np.uint8)),
                                                lambda f: f(np.array([[np.nan, 0.0, 0.0]])), lambda f: f(np.array([[1e308, 0.0, 0.0]]))]),
    "so3_log": (lambda f: f(ROT), [lambda f: f(np.ones((3, 3))), lambda f: f(ROT.astype(np.float32))]),
    "se3_exp": (lambda f: f(np.zeros((1, 6))), [lambda f: f(np.zeros((1, 7))), lambda f: f(np.zeros((1, 6), bool))]),
    "se3_log": (lambda f: f(T16), [lambda f: f(T16[:, :15].copy()), lambda f: f(T16.astype(np.float16))]),
    "integrate_twist": (lambda f: f(T16, TWIST, ONE * 0.04),
                        [lambda f: f(T16, TWIST[:, :5].copy(), ONE), lambda f: f(T16, TWIST, ONE.astype(np.int64)),
                         lambda f: f(np.vstack([T16] * 3), np.vstack([TWIST] * 2), ONE)]),
    "label_velocity": (lambda f: f(T16, POSE6, ONE, False),
                       [lambda f: f(T16, np.ones((1, 7)), ONE, True), lambda f: f(T16, POSE6, ONE.astype(np.float32), False),
                        lambda f: f(T16, POSE6, -ONE, False), lambda f: f(T16, POSE6, ONE * np.inf, True)]),
    "pbvs_velocity": (lambda f: f(T16, POSE6, ONE),
                      [lambda f: f(np.ones((1, 12)), POSE6, ONE), lambda f: f(T16, POSE6, np.ones((1, 2))),
                       lambda f: f(T16, POSE6, 0 * ONE)]),
    "saturate": (lambda f: f(TWIST, 1.0, 1.0), [lambda f: f(TWIST[:, :3].copy(), 1.0, 1.0), lambda f: f(TWIST, -1.0, 1.0),
                                                lambda f: f(TWIST.astype(np.int8), 1.0, 1.0)]),
    "plane_homography": (lambda f: f(K.reshape(1, 9), T16, np.array([[0.0, 0.0, 1.0]]), ONE * 0.7),
                         [lambda f: f(K.reshape(1, 9), T16, np.array([[0.0, 1.0]]), ONE),
                          lambda f: f(K.reshape(1, 9).astype(np.float32), T16, np.array([[0.0, 0.0, 1.0]]), ONE)]),
    "ibvs_velocity": (lambda f: f(PTS, PTS * 0.9, np.ones((1, 4)), None, ONE, "current"),
                      [lambda f: f(PTS, PTS, np.ones((1, 3)), None, ONE, "current"),
                       lambda f: f(PTS, PTS, np.ones((1, 4), np.int64), None, ONE, "current"),
                       lambda f: f(PTS, PTS, np.ones((1, 4)), np.ones((1, 5)), ONE, "current"),
                       lambda f: f(PTS, PTS, np.ones((1, 4)), None, ONE, "both"),
                       lambda f: f(PTS, PTS, np.ones((1, 4)), None, -ONE, "current"),
                       lambda f: f(PTS, PTS, np.full((1, 4), 5e-324), None, ONE, "current")]),
    "render_views": (lambda f: f(SCENE, T16),
                     [lambda f: f(SCENE, np.ones((1, 9))), lambda f: f(SCENE, T16.astype(np.float32)),
                      lambda f: f(SCENE, np.asfortranarray(np.vstack([T16, T16]))),
                      lambda f: f({**SCENE, "image": IMAGE[..., :2].copy()}, T16), lambda f: f({**SCENE, "k": K[:2]}, T16),
                      lambda f: f({**SCENE, "fill": np.zeros(4, np.uint8)}, T16),
                      lambda f: f({**SCENE, "image": IMAGE.astype(np.float64)}, T16),
                      lambda f: f({k: v for k, v in SCENE.items() if k != "fill"}, T16),
                      lambda f: f({**SCENE, "colour": 1}, T16), lambda f: f("scene", T16)]),
    "dominant_color": (lambda f: f(IMAGE, 3, 0, 50),
                       [lambda f: f(IMAGE[..., :2].copy(), 3, 0, 50), lambda f: f(IMAGE.astype(np.int16), 3, 0, 50),
                        lambda f: f(IMAGE, -3, 0, 50), lambda f: f(IMAGE, 3, -1, 50), lambda f: f(GRAY, 3, 0, 50)]),
    "surf_keypoints": (lambda f: f(GRAY), [lambda f: f(IMAGE), lambda f: f(GRAY.astype(np.float32)), lambda f: f(GRAY, 100.0, -1),
                                           lambda f: f(np.asfortranarray(GRAY))]),
    "hessian_response": (lambda f: f(GRAY, 9), [lambda f: f(GRAY, -9), lambda f: f(GRAY.astype(np.int32), 9), lambda f: f(IMAGE, 9),
                                                lambda f: f(np.asfortranarray(GRAY), 9), lambda f: f(GRAY, 9, W + 1)]),
    "point_map": (lambda f: f(np.array([[3.0, 4.0]]), H, W, 5, 1.0),
                  [lambda f: f(np.array([[3.0], [4.0]]), H, W, 5, 1.0), lambda f: f(np.array([[3, 4]]), H, W, 5, 1.0),
                   lambda f: f(np.array([3.0, 4.0]), H, W, 5, 1.0), lambda f: f(np.array([[3.0, 4.0]]), -1, W, 5, 1.0),
                   lambda f: f(np.array([[3.0, 4.0]]), H, W, 4, 1.0), lambda f: f(np.array([[3.0, 4.0]]), 5000, 5000, 5, 1.0),
                   lambda f: f(np.array([[3.0, 4.0]]), H, W, 4105, 1.0)]),
    "default_kernel_side": (lambda f: f(227, 227), [lambda f: f(-1, 227), lambda f: f(227, -5), lambda f: f(2**62, 2**62)]),
    "surf_maps": (lambda f: f(GRAY[None], 5, 1.0),
                  [lambda f: f(GRAY, 5, 1.0), lambda f: f(GRAY[None].astype(np.float64), 5, 1.0),
                   lambda f: f(np.zeros((1, 0, 4), np.uint8), 5, 1.0), lambda f: f(GRAY[None], 5, 1.0, max_points=-1)]),
    "ur5_forward": (lambda f: f(np.zeros((1, 6))), [lambda f: f(np.zeros((1, 5))), lambda f: f(np.zeros((1, 6), np.int64)),
                                                    lambda f: f(np.full((1, 6), np.nan))]),
    "ur5_jacobian": (lambda f: f(np.zeros((1, 6))), [lambda f: f(np.zeros((1, 7))), lambda f: f(np.zeros(6))]),
    "loop_defaults": (lambda f: f(), []),
    "oracle_names": (lambda f: f(), []),
    "log_file_stem": (lambda f: f("runs/a b/model.onnx"), []),
    "aggregate_episodes": (lambda f: f([METRICS, json.dumps(METRICS)]),
                           [lambda f: f([]), lambda f: f([{k: v for k, v in METRICS.items() if k != "steps"}]),
                            lambda f: f([{**METRICS, "stop_reason": "bored"}]), lambda f: f([3]), lambda f: f(METRICS),
                            lambda f: f([{**METRICS, "sign_changes": [0, 1]}]), lambda f: f(["{not json"])]),
    "run_oracle_episodes": (lambda f: f(SCENE, FREE, "pbvs", 0.5, START[None].copy(), REF),
                            [lambda f: f(SCENE, FREE, "pbvs", 0.5, START.copy(), REF),
                             lambda f: f(SCENE, FREE, "pbvs", 0.5, START[None].astype(np.float32), REF),
                             lambda f: f(SCENE, FREE, "pbvs", 0.5, START[None].copy(), REF[:3].copy()),
                             lambda f: f(SCENE, FREE, "pid", 0.5, START[None].copy(), REF),
                             lambda f: f(SCENE, FREE, "pbvs", -0.5, START[None].copy(), REF),
                             lambda f: f(SCENE, {**FREE, "robot": "arm"}, "pbvs", 0.5, START[None].copy(), REF),
                             lambda f: f(SCENE, {**FREE, "dt": "fast"}, "pbvs", 0.5, START[None].copy(), REF),
                             lambda f: f(SCENE, {**FREE, "max_steps": -2}, "pbvs", 0.5, START[None].copy(), REF),
                             lambda f: f(SCENE, {**FREE, "step": 3}, "pbvs", 0.5, START[None].copy(), REF),
                             lambda f: f(SCENE, {"ur5_base": [0.0] * 12}, "pbvs", 0.5, START[None].copy(), REF),
                             lambda f: f(SCENE, {"ur5_hand_eye": np.eye(4).ravel()[:15].tolist()}, "pbvs", 0.5, START[None].copy(), REF),
                             lambda f: f(SCENE, {"ur5_hand_eye": [2.0] * 16}, "pbvs", 0.5, START[None].copy(), REF),
                             lambda f: f(SCENE, {**FREE, "diverge_factor": 0.0}, "pbvs", 0.5, START[None].copy(), REF),
                             lambda f: f(SCENE, FREE, "pbvs", 0.5, START[None].copy(), REF, mcap_paths=["a.mcap", "b.mcap"]),
                             lambda f: f(SCENE, FREE, "pbvs", 0.5, START[None].copy(), REF, image_every=-1),
                             lambda f: f(SCENE, FREE, "ibvs", 0.5, START[None].copy(), REF, ibvs_side=0.0),
                             lambda f: f(SCENE, [1, 2], "pbvs", 0.5, START[None].copy(), REF)]),
    "run_policy_episode": (lambda f: f(SCENE, FREE, _policy, "zero", START, REF),
                           [lambda f: f(SCENE, FREE, _policy, "zero", START[:3].copy(), REF),
                            lambda f: f(SCENE, FREE, _policy, "zero", START, REF.astype(np.float32)),
                            lambda f: f(SCENE, FREE, "not callable", "zero", START, REF),
                            lambda f: f(SCENE, {"ur5_base": [1.0, 0.0]}, _policy, "zero", START, REF),
                            lambda f: f({**SCENE, "normal_world": np.ones(2)}, FREE, _policy, "zero", START, REF)]),
    "Mesh": (lambda f: f(*QUAD),
             [lambda f: f(QUAD[0][:, :2].copy(), *QUAD[1:]),
              lambda f: f(QUAD[0], QUAD[1][:3].copy(), *QUAD[2:]),
              lambda f: f(*QUAD[:2], QUAD[2].astype(np.int64), QUAD[3]),
              lambda f: f(*QUAD[:2], QUAD[2] + 4, QUAD[3]),
              lambda f: f(*QUAD[:3], QUAD[3][..., :2].copy()),
              lambda f: f(np.full((4, 3), np.nan), *QUAD[1:])]),
    "MeshScene": (lambda f: f([(_quad(), np.eye(4), 1)], [0, 0, 0], 0.01),
                  [lambda f: f([(_quad(), np.eye(3), 1)], [0, 0, 0], 0.01),
                   lambda f: f([(_quad(), np.eye(4), 0)], [0, 0, 0], 0.01),
                   lambda f: f([(_quad(), np.eye(4), 2), (_quad(), np.eye(4), 2)], [0, 0, 0], 0.01),
                   lambda f: f([(_quad(), np.eye(4), 1)], [0, 0, 0], 0.0),
                   lambda f: f([(_quad(), np.eye(4), 1)], [0, 0, 0], 0.01, [0.0, 0.0, 2.0]),
                   lambda f: f([], [0, 0, 0], 0.01)]),
    "MeshView": (lambda f: f(_mesh_scene(), K, W, H, LOOK_AT_QUAD),
                 [lambda f: f(_mesh_scene(), K[:2].copy(), W, H, LOOK_AT_QUAD),
                  lambda f: f(_mesh_scene(), K, 0, H, LOOK_AT_QUAD),
                  lambda f: f(_mesh_scene(), K, W, H, LOOK_AT_QUAD[:3].copy()),
                  lambda f: f(_mesh_scene(), K, W, H, LOOKING_AWAY)]),
    "render_mesh": (lambda f: f(_mesh_scene(), K, W, H, LOOK_AT_QUAD.reshape(1, 16)),
                    [lambda f: f(_mesh_scene(), K, W, H, LOOK_AT_QUAD),
                     lambda f: f(_mesh_scene(), K.astype(np.float32), W, H, LOOK_AT_QUAD.reshape(1, 16)),
                     lambda f: f(_mesh_scene(), np.eye(3) * 0, W, H, LOOK_AT_QUAD.reshape(1, 16)),
                     lambda f: f(_mesh_scene(), K, W, H, np.full((1, 16), np.nan))]),
    "EnvBatch": (lambda f: f(_planar(), FREE, REF, 2),
                 [lambda f: f(SCENE, FREE, REF, 2), lambda f: f(_planar(), FREE, REF[:3].copy(), 2),
                  lambda f: f(_planar(), FREE, REF, -1), lambda f: f(_planar(), FREE, REF, 2, reward="fun"),
                  lambda f: f(_planar(), {**FREE, "robot": "arm"}, REF, 2), lambda f: f(_planar(), FREE, REF.astype(np.float32), 2)]),
    "ur5_track": (lambda f: f(REACH, {}),
                  [lambda f: f(REACH[:, :15].copy(), {}), lambda f: f(REACH.astype(np.float32), {}),
                   lambda f: f(np.full((1, 16), np.nan), {}), lambda f: f(REACH, {"speed": 1.0}),
                   lambda f: f(REACH, {"dt": -0.1}), lambda f: f(REACH, {"iterations": -1}),
                   lambda f: f(REACH, {"hand_eye": [1.0] * 15}), lambda f: f(REACH, "settings")]),
    "Scene": (lambda f: f(IMAGE, K, REF, np.array([0.0, 0.0, 1.0]), 0.0, np.zeros(3, np.uint8)),
              [lambda f: f(IMAGE[..., :1].copy(), K, REF, np.array([0.0, 0.0, 1.0]), 0.0, np.zeros(3, np.uint8)),
               lambda f: f(IMAGE, K.astype(np.float32), REF, np.array([0.0, 0.0, 1.0]), 0.0, np.zeros(3, np.uint8)),
               lambda f: f(IMAGE, K, REF[:3].copy(), np.array([0.0, 0.0, 1.0]), 0.0, np.zeros(3, np.uint8)),
               lambda f: f(IMAGE, K, REF, np.array([0.0, 1.0]), 0.0, np.zeros(3, np.uint8)),
               lambda f: f(IMAGE, K, REF, np.array([0.0, 0.0, 1.0]), 0.0, np.zeros(3)),
               lambda f: f(IMAGE, K, REF, np.array([0.0, 0.0, 1.0]), 0.8, np.zeros(3, np.uint8))]),
}


def test_every_public_core_function_is_covered():
    public = {name for name in dir(_core) if not name.startswith("_")}
    assert public == set(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_raises_value_error(name):
    good, bad = CASES[name]
    f = getattr(_core, name)
    good(f)
    for i, call in enumerate(bad):
        with pytest.raises(ValueError) as err:
            call(f)
        # PanicException derives from BaseException, TypeError is not a ValueError: only a real
        # ValueError with a message gets here.
        assert type(err.value) is ValueError and str(err.value), f"{name} bad call {i}: {err.value!r}"


#: Calls that aborted the interpreter (an allocation that cannot succeed), panicked or never
#: returned (an SVD of a matrix with infinite entries) before issue 12; each runs in its own
#: interpreter so that a regression fails this test instead of killing the run.
FATAL = [
    "_core.point_map(np.zeros((0, 2)), 2**31, 2**31, 3, 1.0)",
    "_core.point_map(np.zeros((1, 2)), 4, 4, 2**61 + 1, 1.0)",
    "_core.hessian_response(np.zeros((40, 40), np.uint8), 9, 2**40)",
    "_core.hessian_response(np.zeros((40, 40), np.uint8), 9, 2**62)",
    "_core.ibvs_velocity(np.full((1, 8), 1e300), np.zeros((1, 8)), np.ones((1, 4)), None, np.ones((1, 1)), 'current')",
]


def raises_value_error_alone(call: str) -> None:
    """Runs ``call`` in a fresh interpreter and checks that it raised ``ValueError`` and nothing worse."""
    code = f"import numpy as np\nfrom fusionservo import _core\ntry:\n    {call}\nexcept ValueError as e:\n    print('ValueError:', e)\n"
    try:
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        pytest.fail(f"{call} did not return within 60 s")
    assert r.returncode == 0 and r.stdout.startswith("ValueError: "), f"exit {r.returncode}: {r.stdout}{r.stderr[-1500:]}"


@pytest.mark.parametrize("call", FATAL)
def test_no_abort_panic_or_hang(call):
    raises_value_error_alone(call)


OVERCOMMIT = Path("/proc/sys/vm/overcommit_memory")


@pytest.mark.skipif(not OVERCOMMIT.exists() or OVERCOMMIT.read_text().strip() != "0",
                    reason="relies on Linux's default heuristic overcommit refusing a 3 TB allocation")
def test_render_views_beyond_memory_is_a_value_error():
    # 2^18 views of 2048×2048×3 bytes: 3.3 TB, which the allocator refuses (it aborted before).
    scene = ("{'image': np.zeros((2048, 2048, 3), np.uint8), 'k': np.array([[2e3, 0, 1023.5], [0, 2e3, 1023.5], [0, 0, 1]]), "
             "'reference_pose': np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.7], [0, 0, 0, 1]]), "
             "'normal_world': np.array([0.0, 0, 1]), 'distance_world': 0.0, 'fill': np.zeros(3, np.uint8)}")
    raises_value_error_alone(f"s = {scene}; _core.render_views(s, np.tile(s['reference_pose'].reshape(1, 16), (2**18, 1)))")


def test_point_map_of_n_by_1_points_names_the_expected_shape():
    with pytest.raises(ValueError, match=r"points must be N×2 pixel coordinates \(x, y\), got shape \[2, 1\]"):
        _core.point_map(np.array([[3.0], [4.0]]), H, W, 5, 1.0)


def test_a_short_ur5_base_says_what_was_expected():
    with pytest.raises(ValueError, match=r"settings\['ur5_base'\] must have 16 values \(a 4×4 row-major transform\), got 12"):
        _core.run_oracle_episodes(SCENE, {"ur5_base": [0.0] * 12}, "pbvs", 0.5, START[None].copy(), REF)


def test_a_custom_ur5_hand_eye_carries_the_camera():
    # Camera 0.1 m out along the flange z axis and turned 90° about it, instead of 0.05 m straight.
    hand_eye = np.array([[0.0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0.1], [0, 0, 0, 1]])
    defaults = _core.loop_defaults()
    settings = {"ur5_hand_eye": hand_eye.ravel().tolist(), "max_steps": 5}
    scene = _core.Scene(*(SCENE[k] for k in ("image", "k", "reference_pose", "normal_world", "distance_world", "fill")))
    ep = _core.run_oracle_episodes(scene, settings, "pbvs", 0.5, START[None].copy(), REF)[0]
    assert ep["stop_reason"] in ("max_steps", "converged"), ep["stop_detail"]
    base = np.array(defaults["ur5_base"]).reshape(4, 4)
    for q, pose in zip(ep["joints"], ep["poses"]):
        flange = base @ _core.ur5_forward(q[None].copy()).reshape(4, 4)
        np.testing.assert_allclose(flange @ hand_eye, pose, atol=1e-9)
    np.testing.assert_allclose(ep["poses"][0], START, atol=1e-9)


def test_loop_defaults_are_the_settings_the_loop_takes():
    d = _core.loop_defaults()
    assert d["robot"] == "ur5" and d["diverge_factor"] is None
    assert (d["dt"], d["max_steps"], d["converge_twist"], d["converge_pixel_mse"]) == (0.04, 1000, 1e-5, 25.0)
    assert (d["v_max"], d["w_max"]) == (1.0, np.pi / 2)
    np.testing.assert_array_equal(np.reshape(d["ur5_hand_eye"], (4, 4))[:, 3], [0, 0, 0.05, 1])
    # The dict itself is valid settings: an episode runs with it unchanged but for its length.
    assert _core.run_oracle_episodes(SCENE, {**d, "max_steps": 2}, "pbvs", 0.5, START[None].copy(), REF)[0]["stop_reason"]


def test_default_kernel_side_is_ten_percent_of_the_short_side():
    assert [_core.default_kernel_side(w, h) for w, h in ((1280, 730), (227, 227), (190, 300), (10, 10))] == [73, 23, 19, 3]


def test_scene_handle_renders_like_its_dict_and_pickles():
    scene = _core.Scene(*(SCENE[k] for k in ("image", "k", "reference_pose", "normal_world", "distance_world", "fill")))
    assert (scene.height, scene.width) == (H, W)
    poses = np.stack([REF, START]).reshape(2, 16)
    np.testing.assert_array_equal(_core.render_views(scene, poses), _core.render_views(SCENE, poses))
    np.testing.assert_array_equal(_core.render_views(pickle.loads(pickle.dumps(scene)), poses), _core.render_views(scene, poses))


def test_printed_label_law_diverges_on_the_free_camera():
    settings = {"robot": "free", "diverge_factor": 3.0, "max_steps": 2000}
    printed, label = (_core.run_oracle_episodes(SCENE, settings, law, 0.5, START[None].copy(), REF)[0]
                      for law in ("label-printed", "label"))
    assert printed["controller"] == "label-printed" and printed["stop_reason"] == "diverged"
    assert printed["translation_error"][-1] > 3.0 * printed["translation_error"][0] >= printed["translation_error"][-2]
    assert label["stop_reason"] == "converged"
    assert "label-printed" in _core.oracle_names()


def test_aggregate_matches_numpy():
    rng = np.random.default_rng(3)
    metrics = [{**METRICS, "final_translation_error_m": float(e), "steps": int(s), "success": bool(e < 0.5),
                "stop_reason": r, "steps_to_1cm_1deg": None if e > 0.7 else int(s) // 2}
               for e, s, r in zip(rng.random(7), rng.integers(1, 100, 7), ["converged", "max_steps"] * 3 + ["collision"])]
    a = _core.aggregate_episodes(metrics)
    te = [m["final_translation_error_m"] for m in metrics]
    settled = [m["steps_to_1cm_1deg"] for m in metrics if m["steps_to_1cm_1deg"] is not None]
    assert a == {
        "episodes": 7, "success_rate": float(np.mean([m["success"] for m in metrics])), "strict_success_rate": 1.0,
        "median_final_translation_error_m": float(np.median(te)), "median_final_rotation_error_rad": 1e-4,
        "median_final_pixel_mse": 1.0, "mean_steps": float(np.mean([m["steps"] for m in metrics])),
        "median_steps_to_1cm_1deg": float(np.median(settled)) if settled else None, "mean_sign_changes": 1.0,
        "stop_reasons": {"converged": 3, "max_steps": 3, "collision": 1},
    }
