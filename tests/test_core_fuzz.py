"""Property-based fuzzing of every public entry point of ``fusionservo._core`` and of
``fusionservo.geometry`` (issue 12): random shapes, dtypes, strides, NaN/inf and extreme values
never panic, abort or hang; each call raises ``ValueError`` or returns a result that passes a
cheap independent check (documented shape, finite values, orthonormal rotations, limits kept).

A ``PanicException`` derives from ``BaseException``, so ``except ValueError`` lets it through and
the test fails. Not fuzzed: scalars of the wrong Python type (they raise ``TypeError``, as
builtins do: see tests/test_core_errors.py) and integers beyond i128 (pyo3's ``OverflowError``).
"""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fusionservo import _core
from fusionservo import geometry as g

from test_core_errors import REF, scene_parts

BIG = float(np.finfo(np.float64).max)
#: Values that break naive code: signed zeros, subnormals, overflow-prone magnitudes, NaN and inf.
SPECIAL = np.array([0.0, -0.0, 5e-324, 1e-300, 1e-8, 1e8, 1e154, -1e154, 1e200, 1e300, BIG, -BIG, np.nan, np.inf, -np.inf])
#: How an array's values are drawn: moderate, sprinkled with SPECIAL, finite but huge, tiny.
REGIMES = ["moderate", "moderate", "special", "huge", "tiny"]
#: Integers for counts and sizes: small ones, zero, negatives and ones that overflow usize products.
INTS = st.one_of(st.integers(-3, 40), st.sampled_from([2**31, 2**40, 2**62, 2**64, -(2**63), 2**100]))
FLOATS = st.one_of(st.floats(-4, 4), st.sampled_from(SPECIAL.tolist()))
DTYPES = [np.float32, np.float16, np.int64, np.uint8, np.bool_, np.complex128]


def mostly(valid, fuzz):
    """Three draws in four from ``valid`` (so that calls get past validation), else from ``fuzz``."""
    return st.sampled_from([valid, valid, valid, fuzz]).flatmap(lambda strategy: strategy)


FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
SLOW = settings(max_examples=30, deadline=None, suppress_health_check=list(HealthCheck))


def attempt(call):
    """``call()``'s result, or None when it raised a ``ValueError`` with a message."""
    try:
        return call()
    except ValueError as e:
        assert str(e), f"{type(e).__name__} without a message"
        return None


def values(rng: np.random.Generator, shape, regime: str) -> np.ndarray:
    a = rng.uniform(-4.0, 4.0, shape)
    if regime == "special":
        mask = rng.random(shape) < 0.3
        a[mask] = rng.choice(SPECIAL, size=int(mask.sum()))
    elif regime == "huge":
        a *= 10.0 ** rng.integers(100, 308, shape)
    elif regime == "tiny":
        a *= 1e-310
    return a


def perturbed(rng: np.random.Generator, base: np.ndarray, regime: str, scale: float) -> np.ndarray:
    """``base`` plus ``scale`` times fuzzed values (overflow to inf is one of the cases)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return base + values(rng, base.shape, regime) * scale


def rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    return Rotation.from_rotvec(rng.uniform(-4, 4, (n, 3))).as_matrix()


def transforms(rng: np.random.Generator, n: int, regime: str) -> np.ndarray:
    t = np.tile(np.eye(4), (n, 1, 1))
    t[:, :3, :3] = rotations(rng, n)
    t[:, :3, 3] = values(rng, (n, 3), regime)
    if regime == "special" and n and rng.random() < 0.3:
        t[rng.integers(n), rng.integers(4), rng.integers(4)] = rng.choice(SPECIAL)
    return t


def argument(rng: np.random.Generator, kind: str, n: int, regime: str) -> np.ndarray:
    """``n`` items of one kind of argument: ``vecK``, ``depthK``, ``rot``, ``T``, ``pose``, ``gain``, ``unit``, ``K``."""
    if kind.startswith("vec"):
        return values(rng, (n, int(kind[3:])), regime)
    if kind.startswith("depth"):
        return np.abs(values(rng, (n, int(kind[5:])), regime))
    if kind == "rot":
        r = rotations(rng, n)
        if regime != "moderate":
            r = r * rng.choice([1.0, -1.0, 1.0 + 1e-3]) + values(rng, r.shape, regime) * 1e-9
        return r
    if kind == "T":
        return transforms(rng, n, regime)
    if kind == "pose":
        return argument(rng, rng.choice(["vec6", "T"]), n, regime)
    if kind == "gain":
        return np.abs(values(rng, (n,), regime)) if rng.random() < 0.8 else values(rng, (n,), regime)
    if kind == "unit":
        v = rng.normal(size=(n, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        return v if regime == "moderate" else v + values(rng, v.shape, regime) * 1e-7
    if kind == "K":
        with np.errstate(over="ignore"):
            f, c = np.abs(values(rng, (n,), regime)) * 100, rng.uniform(0, 64, n)
        k = np.zeros((n, 3, 3))
        k[:, 0, 0], k[:, 1, 1], k[:, 0, 2], k[:, 1, 2], k[:, 2, 2] = f, f * rng.uniform(0.9, 1.1), c, c, 1.0
        return k
    raise AssertionError(kind)


@st.composite
def mutated(draw, a: np.ndarray):
    """``a`` as it is (mostly), or with another dtype, rank, width or memory layout, or as a list."""
    how = draw(st.sampled_from(["none"] * 6 + ["dtype", "rank", "width", "strided", "fortran", "list"]))
    if how == "dtype":
        with np.errstate(invalid="ignore", over="ignore"):
            return a.astype(draw(st.sampled_from(DTYPES)))
    if how == "rank":
        return a.reshape(-1) if draw(st.booleans()) else a[None]
    if how == "width" and a.ndim == 2:
        return np.hstack([a, a[:, :1]]) if draw(st.booleans()) or a.shape[1] < 2 else a[:, :-1].copy()
    if how == "strided":
        return np.repeat(a, 2, axis=0)[::2]
    if how == "fortran":
        return np.asfortranarray(a)
    if how == "list":
        return a.tolist()
    return a


def rows(*lens: int) -> int | None:
    """The broadcast row count of row-wise bindings (a batch of one broadcasts), None if they clash."""
    n = max((x for x in lens if x != 1), default=1)
    return n if all(x in (1, n) for x in lens) else None


def check_rotations(r: np.ndarray, tol: float = 1e-9) -> None:
    r = r.reshape(-1, 3, 3)
    assert np.isfinite(r).all()
    np.testing.assert_allclose(r @ r.transpose(0, 2, 1), np.broadcast_to(np.eye(3), r.shape), atol=tol)
    assert (np.linalg.det(r) > 0).all()


def check_rigid(t: np.ndarray, tol: float = 1e-9) -> None:
    t = t.reshape(-1, 4, 4)
    assert np.isfinite(t).all()
    check_rotations(t[:, :3, :3], tol)
    np.testing.assert_array_equal(t[:, 3], np.broadcast_to([0.0, 0, 0, 1], (len(t), 4)))


def check_finite(out: np.ndarray) -> None:
    assert np.isfinite(out).all()


def check_saturated(out: np.ndarray, v_max: float, w_max: float) -> None:
    check_finite(out)
    assert (np.abs(out[:, :3]) <= v_max * (1 + 1e-12)).all() and (np.abs(out[:, 3:]) <= w_max * (1 + 1e-12)).all()


# ---------------------------------------------------------------------------------------------
# Row-wise geometry and kinematics bindings: N×K float64 arrays in, N×M arrays out.

def check_euler(args, out):
    # The angles rebuild the (rigid within 1e-6) input rotation.
    np.testing.assert_allclose(_core.euler_to_matrix(out), args[0], atol=1e-5)
    assert (np.abs(out[:, 1]) <= np.pi / 2 + 1e-12).all() and (np.abs(out[:, [0, 2]]) <= np.pi + 1e-12).all()


def check_pose_matrix(args, out):
    check_rigid(out)
    np.testing.assert_array_equal(out.reshape(-1, 4, 4)[:, :3, 3], args[0][:, :3])


def check_pose_vector(args, out):
    check_finite(out)
    np.testing.assert_array_equal(out[:, :3], args[0].reshape(-1, 4, 4)[:, :3, 3])


def check_angles(out):
    # θ = |ω| ∈ [0, π]: the rotation is the last three columns of a twist and all of a θu.
    check_finite(out)
    assert (np.linalg.norm(out[:, -3:], axis=1) <= np.pi + 1e-12).all()


#: name → (argument kinds, result width, extra positional arguments, check of (arguments, result)).
ROWWISE = {
    "euler_to_matrix": (["vec3"], 9, (), lambda a, out: check_rotations(out)),
    "matrix_to_euler": (["rot"], 3, (), check_euler),
    "pose_to_matrix": (["vec6"], 16, (), check_pose_matrix),
    "matrix_to_pose": (["T"], 6, (), check_pose_vector),
    "so3_exp": (["vec3"], 9, (), lambda a, out: check_rotations(out)),
    "so3_log": (["rot"], 3, (), lambda a, out: check_angles(out)),
    "se3_exp": (["vec6"], 16, (), lambda a, out: check_rigid(out)),
    "se3_log": (["T"], 6, (), lambda a, out: check_angles(out)),
    "integrate_twist": (["T", "vec6", "gain"], 16, (), lambda a, out: check_rigid(out)),
    "label_velocity": (["pose", "pose", "gain"], 6, (False,), lambda a, out: check_finite(out)),
    "pbvs_velocity": (["pose", "pose", "gain"], 6, (), lambda a, out: check_finite(out)),
    "plane_homography": (["K", "T", "unit", "gain"], 9, (), lambda a, out: check_finite(out)),
    "ur5_forward": (["vec6"], 16, (), lambda a, out: check_rigid(out)),
    "ur5_jacobian": (["vec6"], 36, (), lambda a, out: check_finite(out)),
}


@pytest.mark.parametrize("name", sorted(ROWWISE))
@FUZZ
@given(data=st.data())
def test_rowwise_bindings(name, data):
    kinds, width, extra, check = ROWWISE[name]
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), label="seed"))
    n = data.draw(st.integers(0, 3), label="rows")
    lens = [data.draw(mostly(st.sampled_from([n, n, 1]), st.integers(0, 3)), label=f"rows {k}") for k in kinds]
    regime = data.draw(st.sampled_from(REGIMES), label="regime")
    items = [argument(rng, k, n, regime) for k, n in zip(kinds, lens)]
    clean = [a.reshape(len(a), int(np.prod(a.shape[1:]))) for a in items]
    args = [data.draw(mutated(a), label=f"arg {i}") for i, a in enumerate(clean)]
    out = attempt(lambda: getattr(_core, name)(*args, *extra))
    if out is None:
        return
    assert all(type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous and a.ndim == 2 for a in args)
    assert out.shape == (rows(*(a.shape[0] for a in args)), width) and out.dtype == np.float64
    check(args, out)


@FUZZ
@given(data=st.data())
def test_saturate_binding(data):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), label="seed"))
    twist = data.draw(mutated(values(rng, (data.draw(st.integers(0, 3)), 6), data.draw(st.sampled_from(REGIMES)))))
    v_max, w_max = data.draw(FLOATS), data.draw(FLOATS)
    out = attempt(lambda: _core.saturate(twist, v_max, w_max))
    if out is not None:
        assert out.shape == np.shape(twist)
        check_saturated(out, v_max, w_max)


@FUZZ
@given(data=st.data())
def test_ibvs_binding(data):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), label="seed"))
    regime = data.draw(st.sampled_from(REGIMES), label="regime")
    n, p = data.draw(st.integers(0, 3)), data.draw(st.integers(0, 5))
    s = data.draw(mutated(values(rng, (n, 2 * p), regime) * 0.1))
    sd = data.draw(mutated(values(rng, (data.draw(st.sampled_from([n, 1])), 2 * p), regime) * 0.1))
    z = data.draw(mutated(np.abs(values(rng, (n, p), regime))))
    zd = data.draw(st.one_of(st.none(), mutated(np.abs(values(rng, (n, p), regime)))))
    lam = data.draw(mutated(argument(rng, "gain", 1, regime).reshape(1, 1)))
    interaction = data.draw(st.sampled_from(["current", "desired", "mean", "bogus", ""]))
    out = attempt(lambda: _core.ibvs_velocity(s, sd, z, zd, lam, interaction))
    if out is not None:
        assert out.shape == (rows(*(np.shape(a)[0] for a in (s, sd, z, lam) + (() if zd is None else (zd,)))), 6)
        check_finite(out)


@FUZZ
@given(data=st.data())
def test_pose_laws_reject_non_positive_gains(data):
    lam = data.draw(st.one_of(st.floats(max_value=0.0), st.sampled_from([np.nan, np.inf, -np.inf])))
    t = np.eye(4).reshape(1, 16)
    for call in (lambda: _core.label_velocity(t, t, np.full((1, 1), lam), False), lambda: _core.pbvs_velocity(t, t, np.full((1, 1), lam)),
                 lambda: _core.ibvs_velocity(np.zeros((1, 2)), np.zeros((1, 2)), np.ones((1, 1)), None, np.full((1, 1), lam), "current")):
        with pytest.raises(ValueError, match="lam"):
            call()


# ---------------------------------------------------------------------------------------------
# fusionservo.geometry: any batch shape, broadcasting, any array-like.

#: name → (arguments as (kind, item shape), result item shape, check of the flattened result).
GEOMETRY = {
    "euler_to_matrix": ([("vec3", (3,))], (3, 3), check_rotations),
    "matrix_to_euler": ([("rot", (3, 3))], (3,), check_finite),
    "pose_to_matrix": ([("vec6", (6,))], (4, 4), check_rigid),
    "matrix_to_pose": ([("T", (4, 4))], (6,), check_finite),
    "so3_exp": ([("vec3", (3,))], (3, 3), check_rotations),
    "so3_log": ([("rot", (3, 3))], (3,), check_angles),
    "se3_exp": ([("vec6", (6,))], (4, 4), check_rigid),
    "se3_log": ([("T", (4, 4))], (6,), check_angles),
    "integrate_twist": ([("T", (4, 4)), ("vec6", (6,)), ("gain", ())], (4, 4), check_rigid),
    "label_velocity": ([("pose", None), ("pose", None), ("gain", ())], (6,), check_finite),
    "label_velocity_printed": ([("pose", None), ("pose", None), ("gain", ())], (6,), check_finite),
    "pbvs_velocity": ([("pose", None), ("pose", None), ("gain", ())], (6,), check_finite),
    "plane_homography": ([("K", (3, 3)), ("T", (4, 4)), ("unit", (3,)), ("gain", ())], (3, 3), check_finite),
}


@st.composite
def batch_shapes(draw, count: int):
    """``count`` leading shapes that usually broadcast together (dropped or unit dimensions), sometimes not."""
    lead = tuple(draw(st.lists(st.integers(0, 3), max_size=3)))
    out = []
    for _ in range(count):
        shape = list(lead[draw(st.integers(0, len(lead))):])
        shape = [1 if draw(st.integers(0, 3)) == 0 else s for s in shape]
        if draw(st.integers(0, 15)) == 0:
            shape = [draw(st.integers(2, 4))] + shape
        out.append(tuple(shape))
    return out


@st.composite
def array_like(draw, rng, kind: str, lead: tuple[int, ...], item: tuple[int, ...], regime: str):
    """An argument of ``lead + item`` values, as an array of another dtype or layout, a list or a
    scalar; rarely one with more dimensions than numpy can broadcast (issue 12: 41)."""
    n = int(np.prod(lead, dtype=np.int64))
    a = argument(rng, kind, n, regime).reshape(lead + item)
    how = draw(st.sampled_from(["none"] * 8 + ["int", "bool", "list", "fortran", "strided", "deep"]))
    if how == "int":
        with np.errstate(invalid="ignore"):
            return a.astype(np.int64)
    if how == "bool":
        return a.astype(bool)
    if how == "list" and a.size:
        return a.tolist()
    if how == "fortran" and a.ndim >= 2:
        return np.asfortranarray(a)
    if how == "strided" and a.ndim:
        return np.repeat(a, 2, axis=-1)[..., ::2]
    if how == "deep":
        return a.reshape((1,) * (41 - a.ndim) + a.shape) if a.ndim < 41 else a
    return a


@pytest.mark.parametrize("name", sorted(GEOMETRY))
@FUZZ
@given(data=st.data())
def test_geometry_functions(name, data):
    specs, item_out, check = GEOMETRY[name]
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), label="seed"))
    regime = data.draw(st.sampled_from(REGIMES), label="regime")
    leads = data.draw(batch_shapes(len(specs)), label="leads")
    args = []
    for (kind, item), lead in zip(specs, leads):
        kind = rng.choice(["vec6", "T"]) if kind == "pose" else kind
        item = {"vec6": (6,), "T": (4, 4)}[kind] if item is None else item
        args.append(data.draw(array_like(rng, kind, lead, item, regime), label=kind))
    out = attempt(lambda: getattr(g, name)(*args))
    if out is None:
        return
    arrays = [np.asarray(a) for a in args]
    assert not any(a.dtype == bool or a.ndim > 32 for a in arrays), "bool or 41-D input accepted"
    lead = np.broadcast_shapes(*leads)
    assert out.shape == lead + item_out and out.dtype == np.float64
    check(out.reshape((-1,) + item_out))


@FUZZ
@given(data=st.data())
def test_geometry_saturate_and_ibvs(data):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), label="seed"))
    regime = data.draw(st.sampled_from(REGIMES), label="regime")
    (lead,) = data.draw(batch_shapes(1))
    twist = data.draw(array_like(rng, "vec6", lead, (6,), regime))
    v_max, w_max = data.draw(FLOATS), data.draw(FLOATS)
    out = attempt(lambda: g.saturate(twist, v_max, w_max))
    if out is not None:
        assert out.shape == lead + (6,) and np.asarray(twist).dtype != bool
        check_saturated(out.reshape(-1, 6), v_max, w_max)
    p = data.draw(st.integers(1, 4))
    pts = [data.draw(array_like(rng, "vec2", lead + (p,), (2,), regime)) for _ in range(2)]
    depths = data.draw(array_like(rng, f"depth{p}", lead, (p,), regime))
    lam = data.draw(array_like(rng, "gain", (), (), regime))
    interaction = data.draw(st.sampled_from(["current", "desired", "mean"]))
    zd = depths if interaction != "current" else None
    out = attempt(lambda: g.ibvs_velocity(pts[0], pts[1], depths, lam, interaction, desired_depths=zd))
    if out is not None:
        assert out.shape == lead + (6,)
        check_finite(out)


# ---------------------------------------------------------------------------------------------
# Vision bindings: small uint8 images of any shape and layout.

@st.composite
def grays(draw, rank: int = 2):
    """A small grey image (or a batch of them), textured or flat, in any layout or dtype."""
    sides = mostly(st.integers(1, 48), st.just(0))
    shape = tuple(draw(mostly(st.integers(1, 3), st.just(0))) for _ in range(rank - 2)) + (draw(sides), draw(sides))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    a = rng.integers(0, 256, shape, dtype=np.uint8) if draw(st.booleans()) else np.full(shape, draw(st.integers(0, 255)), np.uint8)
    return draw(mutated(a))


@SLOW
@given(gray=grays(), threshold=mostly(st.floats(0, 2000), FLOATS), octaves=mostly(st.integers(1, 4), INTS),
       layers=mostly(st.integers(1, 4), INTS))
def test_surf_keypoints(gray, threshold, octaves, layers):
    out = attempt(lambda: _core.surf_keypoints(gray, threshold, octaves, layers))
    if out is not None:
        h, w = gray.shape
        assert out.ndim == 2 and out.shape[1] == 5 and np.isfinite(out).all()
        assert ((out[:, 0] >= -0.5) & (out[:, 0] <= w - 0.5) & (out[:, 1] >= -0.5) & (out[:, 1] <= h - 0.5)).all()


@FUZZ
@given(gray=grays(), filter_size=mostly(st.integers(3, 30), INTS), step=mostly(st.integers(1, 4), INTS), paper=st.booleans())
def test_hessian_response(gray, filter_size, step, paper):
    out = attempt(lambda: _core.hessian_response(gray, filter_size, step, paper))
    if out is not None:
        assert out.dtype == np.float32 and out.ndim == 2 and np.isfinite(out).all()
        assert out.shape[0] <= gray.shape[0] and out.shape[1] <= gray.shape[1]


@FUZZ
@given(data=st.data(), height=mostly(st.integers(1, 40), INTS), width=mostly(st.integers(1, 40), INTS),
       f_s=mostly(st.integers(0, 7).map(lambda k: 2 * k + 1), INTS), f_sd=mostly(st.floats(0.1, 10), FLOATS))
def test_point_map(data, height, width, f_s, f_sd):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    with np.errstate(over="ignore"):  # extreme regimes overflow to inf on purpose
        points = data.draw(mutated(values(rng, (data.draw(st.integers(0, 4)), 2), data.draw(st.sampled_from(REGIMES))) * 10))
    out = attempt(lambda: _core.point_map(points, height, width, f_s, f_sd))
    if out is not None:
        assert out.shape == (height, width) and out.dtype == np.uint8


@FUZZ
@given(width=INTS, height=INTS)
def test_default_kernel_side(width, height):
    side = attempt(lambda: _core.default_kernel_side(width, height))
    if side is not None:
        assert side >= 3 and side % 2 == 1 and abs(side - 0.1 * min(width, height)) <= max(1.0, 3 - 0.1 * min(width, height))


@SLOW
@given(batch=grays(rank=3), f_s=mostly(st.integers(0, 7).map(lambda k: 2 * k + 1), INTS), f_sd=mostly(st.floats(0.1, 10), FLOATS),
       octaves=mostly(st.sampled_from([1, 2]), st.sampled_from([0, 17])), max_points=st.one_of(st.none(), INTS))
def test_surf_maps(batch, f_s, f_sd, octaves, max_points):
    out = attempt(lambda: _core.surf_maps(batch, f_s, f_sd, 100.0, octaves, 2, max_points))
    if out is not None:
        assert out.shape == batch.shape and out.dtype == np.uint8


@SLOW
@given(data=st.data(), k=mostly(st.integers(1, 8), INTS), seed=mostly(st.integers(0, 100), INTS),
       max_iter=mostly(st.integers(1, 20), st.sampled_from([0, -1, 2**64])))
def test_dominant_color(data, k, seed, max_iter):
    shape = (data.draw(mostly(st.integers(1, 12), st.just(0))), data.draw(st.integers(1, 12)), data.draw(mostly(st.just(3), st.sampled_from([1, 4]))))
    colour = np.array(data.draw(st.lists(st.integers(0, 255), min_size=3, max_size=3)), np.uint8)
    image = data.draw(mutated(np.broadcast_to(colour[: shape[2]] if shape[2] <= 3 else 7, shape).copy()))
    out = attempt(lambda: _core.dominant_color(image, k, seed, max_iter))
    if out is not None:
        # A flat image has one colour: that is its dominant colour.
        np.testing.assert_array_equal(out, colour)


# ---------------------------------------------------------------------------------------------
# Scenes, rendering and episodes: a tiny scene, extreme parameters.

H = W = 12
PARTS = scene_parts(H, 12.0)


@st.composite
def scene_parts(draw):
    """The six parts of a scene, one of them (rarely more) replaced by a fuzzed value."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    parts = dict(PARTS)
    regime = draw(st.sampled_from(REGIMES))
    for key in draw(st.lists(st.sampled_from(sorted(PARTS)), max_size=2)):
        if key == "image":
            shape = (draw(st.integers(0, 6)), draw(st.integers(0, 6)), draw(st.sampled_from([3, 3, 1])))
            parts[key] = draw(mutated(rng.integers(0, 256, shape, dtype=np.uint8)))
        elif key == "distance_world":
            parts[key] = draw(FLOATS)
        elif key == "fill":
            parts[key] = draw(mutated(rng.integers(0, 256, draw(st.integers(0, 4)), dtype=np.uint8)))
        else:
            base = np.asarray(PARTS[key], float)
            parts[key] = draw(mutated(perturbed(rng, base, regime, draw(st.sampled_from([0.0, 1e-3, 1.0])))))
    return parts


def scene_args(parts: dict) -> list:
    return [parts[k] for k in ("image", "k", "reference_pose", "normal_world", "distance_world", "fill")]


@SLOW
@given(parts=scene_parts(), data=st.data())
def test_scene_and_render_views(parts, data):
    scene = attempt(lambda: _core.Scene(*scene_args(parts)))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    poses = perturbed(rng, np.tile(REF, (data.draw(st.integers(0, 3)), 1, 1)), data.draw(st.sampled_from(REGIMES)),
                      data.draw(st.sampled_from([0.0, 1e-2, 1.0])))
    poses = data.draw(mutated(poses.reshape(-1, 16)))
    for s in ([parts] if scene is None else [scene, pickle.loads(pickle.dumps(scene))]):
        views = attempt(lambda s=s: _core.render_views(s, poses))
        if views is not None:
            assert scene is not None, "render_views accepted a dict that Scene refused"
            assert views.shape == (np.shape(poses)[0], scene.height, scene.width, 3) and views.dtype == np.uint8


rendered: list[bool] = []  # which draws got as far as rendering a view (checked below)


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_meshes_mesh_scenes_and_render_mesh(data):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    regime = data.draw(st.sampled_from(REGIMES))
    n_v, n_t = data.draw(mostly(st.just(4), st.integers(0, 8))), data.draw(st.integers(0, 8))
    fan = np.array([[0, 1, 2], [0, 2, 3]], np.uint32)  # valid for the usual 4 vertices
    parts = {"positions": np.c_[values(rng, (n_v, 2), regime) * 0.1, np.abs(values(rng, (n_v, 1), regime)) + 0.5],
             "texcoords": values(rng, (n_v, 2), regime),
             "triangles": data.draw(mostly(st.just(fan), st.just(rng.integers(0, max(n_v, 1) + 2, (n_t, 3)).astype(np.uint32)))),
             "texture": rng.integers(0, 256, (data.draw(mostly(st.just(2), st.integers(0, 3))), 3, 3), dtype=np.uint8)}
    # One argument at a time gets another dtype, rank, width or layout, so that most draws get far.
    which = data.draw(st.sampled_from(["none"] * 4 + sorted(parts)))
    if which != "none":
        parts[which] = data.draw(mutated(parts[which]))
    positions, texcoords, triangles, texture = (parts[k] for k in ("positions", "texcoords", "triangles", "texture"))
    mesh = attempt(lambda: _core.Mesh(positions, texcoords, triangles, texture))
    if mesh is None:
        return
    assert 0 < mesh.n_triangles and 0 < mesh.n_vertices
    pose = perturbed(rng, np.eye(4), regime, data.draw(st.sampled_from([0.0, 0.0, 0.0, 1e-9, 1.0])))
    ids = data.draw(mostly(st.just([1, 2]), st.lists(st.integers(0, 3), min_size=1, max_size=2)))
    near = data.draw(mostly(st.just(0.01), FLOATS))
    light = data.draw(mostly(st.just(None), st.one_of(st.just([0.0, 0.0, 1.0]), st.lists(FLOATS, min_size=3, max_size=3))))
    scene = attempt(lambda: _core.MeshScene([(mesh, pose, i) for i in ids], [1, 2, 3], near, light, 0.3))
    if scene is None:
        return
    k = data.draw(mostly(st.just(np.array([[10.0, 0, 3.5], [0, 10.0, 2.5], [0, 0, 1]])), st.just(argument(rng, "K", 1, regime)[0])))
    width, height = data.draw(mostly(st.just(8), st.integers(0, 12))), data.draw(mostly(st.just(6), st.integers(0, 12)))
    poses = perturbed(rng, np.tile(np.eye(4), (data.draw(mostly(st.just(1), st.integers(0, 2))), 1, 1)), regime,
                      data.draw(st.sampled_from([0.0, 0.1])))
    poses = data.draw(mostly(st.just(poses.reshape(-1, 16)), mutated(poses.reshape(-1, 16))))
    out = attempt(lambda: _core.render_mesh(scene, k, width, height, poses))
    rendered.append(out is not None and np.size(poses) > 0)
    if out is not None:
        rgb, depth, mask = out
        n = np.shape(poses)[0]
        assert rgb.shape == (n, height, width, 3) and depth.shape == mask.shape == (n, height, width)
        assert set(np.unique(mask).tolist()) <= {0, *ids}
        assert (np.isnan(depth) == (mask == 0)).all() and (depth[mask > 0] > 0).all()
    view = attempt(lambda: _core.MeshView(scene, k, width, height, np.asarray(poses, np.float64).reshape(-1, 4, 4)[0]
                                          if np.size(poses) >= 16 else np.eye(4)))
    assert view is None or (view.width, view.height) == (width, height)


METRICS = {"stop_reason": "converged", "steps": 10, "final_translation_error_m": 1e-4, "final_rotation_error_rad": 1e-4,
           "final_pixel_mse": 1.0, "steps_to_1cm_1deg": 3, "steps_to_1mm_01deg": 5, "sign_changes": [0, 1, 0, 0, 0, 0],
           "total_variation": [0.1] * 6, "success": True, "strict_success": True}
JSONISH = st.recursive(st.one_of(st.none(), st.booleans(), INTS, FLOATS, st.text(max_size=5)),
                       lambda inner: st.one_of(st.lists(inner, max_size=6), st.dictionaries(st.text(max_size=5), inner, max_size=3)),
                       max_leaves=8)


@FUZZ
@given(edits=mostly(st.just([]), st.lists(st.tuples(st.sampled_from(sorted(METRICS)), JSONISH), max_size=2)),
       count=mostly(st.integers(1, 3), st.just(0)),
       as_text=st.booleans())
def test_aggregate_episodes(edits, count, as_text):
    m = {**METRICS, **dict(edits)}
    items = [json.dumps(m) if as_text else m] * count
    out = attempt(lambda: _core.aggregate_episodes(items))
    if out is not None:
        assert out["episodes"] == count and 0.0 <= out["success_rate"] <= 1.0


def loop_settings(valid: bool):
    """Settings dicts whose keys are valid (``max_steps`` ≤ 3, for speed) or fuzzed."""
    pick = (lambda ok, bad: ok) if valid else (lambda ok, bad: st.one_of(ok, bad))
    return st.fixed_dictionaries({"max_steps": pick(st.integers(1, 3), st.sampled_from([0, -1, 2**70]))}, optional={
        "robot": pick(st.sampled_from(["free", "ur5"]), st.just("arm")), "dt": pick(st.floats(0.01, 0.1), FLOATS),
        "v_max": pick(st.floats(0.1, 2), FLOATS), "w_max": pick(st.floats(0.1, 2), FLOATS),
        "converge_twist": pick(st.floats(0, 1e-3), FLOATS), "converge_pixel_mse": pick(st.floats(0, 50), FLOATS),
        "diverge_factor": pick(st.one_of(st.none(), st.floats(1.5, 10)), FLOATS),
        **({} if valid else {"ur5_base": st.lists(FLOATS, min_size=12, max_size=16)}),
    })


SETTINGS = mostly(loop_settings(valid=True), loop_settings(valid=False))


def check_episode(e: dict) -> None:
    n = len(e["time"])
    assert e["poses"].shape == (n, 4, 4) and e["commanded_twist"].shape == (n, 6) and e["final_image"].shape == (H, W, 3)
    json.loads(e["metrics"])


@SLOW
@given(data=st.data(), settings_=SETTINGS, controller=mostly(st.sampled_from(["pbvs", "label", "label-printed", "ibvs"]), st.just("pid")),
       lam=mostly(st.floats(0.1, 2), FLOATS), ibvs_side=mostly(st.floats(0.05, 0.3), FLOATS))
def test_run_oracle_episodes(data, settings_, controller, lam, ibvs_side):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    regime = data.draw(st.sampled_from(REGIMES))
    starts = perturbed(rng, np.tile(REF, (data.draw(st.integers(0, 2)), 1, 1)), regime, data.draw(mostly(st.just(0.0), st.sampled_from([1e-2, 1.0]))))
    starts[:, :3, 3] += rng.uniform(-0.02, 0.02, (len(starts), 3))
    desired = perturbed(rng, REF, regime, data.draw(mostly(st.just(0.0), st.just(1e-2))))
    starts, desired = (data.draw(mostly(st.just(a), mutated(a))) for a in (starts, desired))
    out = attempt(lambda: _core.run_oracle_episodes(PARTS, settings_, controller, lam, starts, desired, ibvs_side))
    if out is not None:
        assert len(out) == len(starts)
        for e in out:
            check_episode(e)


@SLOW
@given(data=st.data(), settings_=SETTINGS,
       reply=mostly(st.lists(mostly(st.floats(-0.1, 0.1), FLOATS), min_size=6, max_size=6), st.one_of(st.lists(FLOATS, max_size=7), JSONISH)))
def test_run_policy_episode(data, settings_, reply):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    start = perturbed(rng, REF, data.draw(st.sampled_from(REGIMES)), data.draw(mostly(st.just(0.0), st.sampled_from([1e-2, 1.0]))))
    start = data.draw(mutated(start))

    def policy(current, desired):
        assert current.shape == desired.shape == (H, W, 3)
        return reply

    out = attempt(lambda: _core.run_policy_episode(PARTS, settings_, policy, "fuzz", start, REF))
    if out is not None:
        check_episode(out)


stepped: list[bool] = []  # which draws got as far as a step of the batch (checked below)


@SLOW
@given(data=st.data(), settings_=SETTINGS, n=mostly(st.integers(1, 3), INTS),
       reward=mostly(st.sampled_from(["pose", "pixel"]), st.text(max_size=5)))
def test_env_batch(data, settings_, n, reward):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    fuzzed = data.draw(st.sampled_from(["none", "desired", "starts", "actions", "active"]))  # one input at a time
    regime = data.draw(st.sampled_from(REGIMES))

    def arg(name: str, a: np.ndarray, scale: float) -> np.ndarray:
        return data.draw(mutated(perturbed(rng, a, regime, data.draw(st.sampled_from([scale, 1.0]))))) if name == fuzzed else a

    env = attempt(lambda: _core.EnvBatch(_core.Scene(*scene_args(PARTS)), settings_, arg("desired", REF, 1e-2), n, reward))
    if env is None:
        return
    attempt(lambda: env.reset(list(range(env.n)), arg("starts", np.tile(REF, (env.n, 1, 1)), 1e-2)))
    actions = arg("actions", np.zeros((env.n, 6)), 0.05)
    active = data.draw(mutated(np.ones(env.n, bool))) if fuzzed == "active" else np.ones(env.n, bool)
    out = attempt(lambda: env.step(actions, active))
    stepped.append(out is not None)
    if out is not None:
        assert out["reward"].shape == out["terminated"].shape == out["truncated"].shape == (env.n,)
        assert np.isfinite(out["reward"]).all()


tracked: list[bool] = []  # which draws tracked at least one pose (checked below)


#: Valid values of ``ur5_track``'s settings, key by key (the fuzz mixes in invalid ones).
TRACK_SETTINGS = {"dt": st.floats(0.01, 0.1), "damping": st.floats(1e-4, 0.1), "iterations": st.integers(1, 50),
                  "position_tolerance": st.floats(1e-4, 1e-2), "rotation_tolerance": st.floats(1e-3, 0.1),
                  "margin": st.floats(0.0, 0.01), "joint_speed_max": st.floats(1.0, 6.0)}


@FUZZ
@given(data=st.data(), settings_=st.fixed_dictionaries({}, optional={
    k: mostly(v, st.one_of(FLOATS, INTS, st.text(max_size=3))) for k, v in TRACK_SETTINGS.items()}))
def test_ur5_track(data, settings_):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    q = np.array([[0.0, -1.2, 1.5, -1.8, -1.57, 0.0]]) + np.linspace(0, 0.05, data.draw(st.integers(0, 4)))[:, None]
    reach = _core.ur5_forward(q).reshape(-1, 16)
    moved = reach.copy()
    moved[:, [3, 7, 11]] += rng.uniform(-1e-3, 1e-3, (len(reach), 3))  # rigid still: only the translations move
    fuzzed = st.tuples(st.sampled_from(REGIMES), st.sampled_from([1e-3, 1.0])).flatmap(lambda rs: mutated(perturbed(rng, reach, *rs)))
    targets = data.draw(mostly(st.just(moved), fuzzed))
    out = attempt(lambda: _core.ur5_track(targets, settings_))
    tracked.append(out is not None and len(out["joints"]) > 0)
    if out is not None:
        joints = np.asarray(out["joints"])
        assert joints.ndim == 2 and joints.shape[1] == 6 and len(joints) <= len(targets) and np.isfinite(joints).all()
        assert out["stop"] is None or (isinstance(out["stop"], str) and out["stop"])


@FUZZ
@given(name=st.text(max_size=20))
def test_log_file_stem_and_constants(name):
    stem = attempt(lambda: _core.log_file_stem(name))
    assert stem is None or (0 < len(stem) <= 120 and "/" not in stem and stem[0] not in "._")
    assert set(_core.loop_defaults()) >= {"dt", "max_steps"} and "pbvs" in _core.oracle_names()


def test_mesh_fuzzing_reached_the_renderer():
    # Runs after the fuzz test above (file order): a strategy that never renders tests nothing.
    assert sum(rendered) >= 5, f"{sum(rendered)} of {len(rendered)} draws rendered"


def test_env_and_tracking_fuzzing_reached_the_loop():
    # Runs after the fuzz tests above (file order): draws that all fail validation test nothing.
    assert sum(stepped) >= 3, f"{sum(stepped)} of {len(stepped)} draws stepped"
    assert sum(tracked) >= 3, f"{sum(tracked)} of {len(tracked)} draws tracked"


def test_every_public_core_function_is_fuzzed():
    fuzzed = set(ROWWISE) | {"saturate", "ibvs_velocity", "surf_keypoints", "hessian_response", "point_map",
                             "default_kernel_side", "surf_maps", "dominant_color", "Scene", "render_views",
                             "aggregate_episodes", "run_oracle_episodes", "run_policy_episode", "log_file_stem",
                             "loop_defaults", "oracle_names", "Mesh", "MeshScene", "MeshView", "render_mesh", "EnvBatch",
                             "ur5_track"}
    assert {n for n in dir(_core) if not n.startswith("_")} == fuzzed
    assert set(g.__all__) - {"DEFAULT_V_MAX", "DEFAULT_W_MAX", "TWIST_CHANNELS"} == set(GEOMETRY) | {"saturate", "ibvs_velocity"}
