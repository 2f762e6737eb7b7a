"""Benchmark: the RGB-D rasterizer against pybullet's TinyRenderer on the same mesh, same run.

    python bench/bench_mesh_render.py [--size 227] [--triangles 20000] [--frames 200] [--repeat 3] [--dump PATH]

The scene is the Middlebury motorcycle's mesh (``rgbd:motorcycle``), its grid unmerged and
coarsened until it has ``--triangles`` triangles or fewer, seen through its left camera scaled to a
``size × size`` image, from ``frames`` poses a few centimetres around the left camera. Timed:
(a) one frame per call (the servo loop's case: two bands of rows on two threads), (b) all frames in one batched call
(both cores), (c) pybullet's TinyRenderer (``getCameraImage(..., renderer=ER_TINY_RENDERER)``,
RGB + depth + segmentation, as ours gives) on the same vertices, texture coordinates and
texture, when pybullet is installed (``pip install pybullet``: a benchmark dependency only);
(d) the UR5 servo loop with PBVS, one episode of ``--loop-steps`` steps (one thread), on
``rgbd:motorcycle`` at ``size`` (its default mesh, flat cells merged) and on the planar ``builtin:coffee``.
Targets (issue 13): batched ≥ 1,000 frames/s at 227×227 for 20k triangles on 2 cores,
≥ 10× TinyRenderer's frames/s, and the loop on a mesh scene ≥ 1,000 steps/s.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile

import numpy as np

from _timing import best
from fusionservo import _core
from fusionservo import geometry as g
from fusionservo.data.depth_mesh import grid_mesh
from fusionservo.data.mesh_scene import MeshScene, motorcycle, motorcycle_capture
from fusionservo.data.scene import Scene
from fusionservo.loop.servo import LoopSettings, run_episodes, start_poses


def scaled_camera(K: np.ndarray, src_w: int, size: int) -> np.ndarray:
    """The left camera scaled to ``size`` pixels across, its principal point centred vertically."""
    s = size / src_w
    out = K.copy()
    out[0, 0] *= s
    out[1, 1] *= s
    out[0, 2] = (K[0, 2] + 0.5) * s - 0.5
    out[1, 2] = (size - 1) / 2
    return out


def tiny_renderer(mesh_parts, K: np.ndarray, size: int, mats: np.ndarray):
    """A callable rendering every pose with pybullet's TinyRenderer, or None without pybullet."""
    try:
        import pybullet as pb
    except ImportError:
        return None
    import cv2

    positions, texcoords, triangles, texture = mesh_parts
    client = pb.connect(pb.DIRECT)
    path = os.path.join(tempfile.mkdtemp(), "texture.png")
    cv2.imwrite(path, cv2.cvtColor(texture, cv2.COLOR_RGB2BGR))
    h, w = texture.shape[:2]
    uvs = np.c_[texcoords[:, 0] / (w - 1), 1.0 - texcoords[:, 1] / (h - 1)]
    shape = pb.createVisualShape(pb.GEOM_MESH, vertices=positions.tolist(), indices=triangles.reshape(-1).tolist(),
                                 uvs=uvs.tolist(), physicsClientId=client)
    body = pb.createMultiBody(baseVisualShapeIndex=shape, physicsClientId=client)
    pb.changeVisualShape(body, -1, textureUniqueId=pb.loadTexture(path, physicsClientId=client), physicsClientId=client)
    near, far = 0.01, 20.0
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    # OpenGL projection of the pinhole K (column-major, as pybullet reads it).
    proj = np.array([[2 * fx / size, 0, 1 - 2 * (cx + 0.5) / size, 0], [0, 2 * fy / size, 2 * (cy + 0.5) / size - 1, 0],
                     [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)], [0, 0, -1, 0]])
    flip = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera axes to OpenGL's
    views = [(flip @ np.linalg.inv(m)).T.reshape(-1).tolist() for m in mats]
    proj_list = proj.T.reshape(-1).tolist()

    def run():
        for view in views:
            pb.getCameraImage(size, size, view, proj_list, renderer=pb.ER_TINY_RENDERER, physicsClientId=client)

    return run


def dump(path: str, scene, cap, step: int, K: np.ndarray, mats: np.ndarray, size: int) -> None:
    """The raw little-endian file of ``crates/fusionservo-render/examples/frames.rs``: six u64
    counts (vertices, triangles, texture width and height, poses, image side), then f64 near, the
    object's 4×4 pose, positions, texture coordinates, u32 triangles, the RGB texture, f64 K and
    the 4×4 camera poses, all row-major."""
    import struct

    positions, texcoords, triangles = grid_mesh(cap.depth, cap.K_left, step, 0.05)
    tex = np.ascontiguousarray(cap.left)
    with open(path, "wb") as f:
        f.write(struct.pack("<6Q", len(positions), len(triangles), tex.shape[1], tex.shape[0], len(mats), size))
        f.write(struct.pack("<d", scene.near))
        parts = [(scene.objects[0].pose, np.float64), (positions, np.float64), (texcoords, np.float64),
                 (triangles, np.uint32), (tex, np.uint8), (K, np.float64), (mats, np.float64)]
        for a, t in parts:
            f.write(np.ascontiguousarray(a, t).tobytes())
    print(f"{len(triangles)} triangles, {len(mats)} poses written to {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=227)
    ap.add_argument("--triangles", type=int, default=20000)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--loop-steps", type=int, default=300)
    ap.add_argument("--dump", metavar="PATH", help="write the mesh, camera and poses as the raw file the Rust harness reads "
                    "(cargo run --release -p fusionservo-render --example frames -- batch 200 --file PATH) and stop")
    args = ap.parse_args()

    cap = motorcycle_capture()
    step = 1
    while len(grid_mesh(cap.depth, cap.K_left, step, 0.05)[2]) > args.triangles:
        step += 1
    scene = motorcycle(step, flat_tolerance=0.0)[0]  # the grid itself: TinyRenderer gets the same mesh
    n_tri = scene.objects[0].mesh.n_triangles
    K = scaled_camera(scene.K, scene.size[1], args.size)
    rng = np.random.default_rng(0)
    mats = g.pose_to_matrix(scene.reference_pose) @ g.pose_to_matrix(rng.normal(0, [0.02, 0.02, 0.05, 0.01, 0.01, 0.02], (args.frames, 6)))
    flat = np.ascontiguousarray(mats.reshape(-1, 16))
    if args.dump:
        dump(args.dump, scene, cap, step, K, mats, args.size)
        return

    def one_by_one():
        for row in flat:
            _core.render_mesh(scene._core, K, args.size, args.size, row[None])

    single = best(one_by_one, args.repeat) / args.frames
    batched = best(lambda: _core.render_mesh(scene._core, K, args.size, args.size, flat), args.repeat) / args.frames
    seen = float((_core.render_mesh(scene._core, K, args.size, args.size, flat[:1])[2] > 0).mean())
    result = {"size": args.size, "triangles": n_tri, "grid_step": step, "frames": args.frames, "cores": os.cpu_count(),
              "covered_fraction": round(seen, 3), "single_frame_ms": single * 1e3, "batched_frames_per_s": 1 / batched,
              "single_frames_per_s": 1 / single}
    print(f"{n_tri} triangles (motorcycle grid step {step}) at {args.size}×{args.size}, {seen:.0%} of the image covered")
    print(f"ours: {single * 1e3:.2f} ms per frame one at a time ({1 / single:.0f} frames/s), "
          f"batched {1 / batched:.0f} frames/s on {os.cpu_count()} cores (target ≥ 1,000)")
    positions, texcoords, triangles = grid_mesh(cap.depth, cap.K_left, step, 0.05)
    ref = g.pose_to_matrix(scene.reference_pose)  # where the scene places the capture's camera
    world = positions @ ref[:3, :3].T + ref[:3, 3]
    tiny = tiny_renderer((world, texcoords, triangles, cap.left), K, args.size, mats[: max(10, args.frames // 10)])
    if tiny is None:
        print("pybullet not installed: TinyRenderer not measured (pip install pybullet)")
    else:
        n_tiny = max(10, args.frames // 10)
        t_tiny = best(tiny, args.repeat) / n_tiny
        result |= {"tiny_renderer_frames_per_s": 1 / t_tiny, "ratio_batched_over_tiny": t_tiny / batched,
                   "ratio_single_over_tiny": t_tiny / single}
        print(f"pybullet TinyRenderer: {1 / t_tiny:.0f} frames/s; ours batched {t_tiny / batched:.1f}×, "
              f"one at a time {t_tiny / single:.1f}× (target ≥ 10×)")
    def loop_steps_per_s(s) -> float:
        settings = LoopSettings(max_steps=args.loop_steps, converge_twist=0.0)
        starts = start_poses(s, 1, 1000)

        def episode():
            (r,) = run_episodes(s, "pbvs", starts, lam=0.25, settings=settings)
            assert len(r.time) - 1 == args.loop_steps

        return args.loop_steps / best(episode, args.repeat)

    moto = MeshScene.load("rgbd:motorcycle", args.size)
    result["loop_mesh_triangles"] = moto.objects[0].mesh.n_triangles
    result["loop_steps_per_s_mesh"] = loop_steps_per_s(moto)
    result["loop_steps_per_s_planar"] = loop_steps_per_s(Scene.load("builtin:coffee", args.size))
    print(f"servo loop, PBVS: {result['loop_steps_per_s_mesh']:.0f} steps/s on rgbd:motorcycle "
          f"({result['loop_mesh_triangles']} triangles), {result['loop_steps_per_s_planar']:.0f} on planar coffee "
          "(target ≥ 1,000 on the mesh)")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
