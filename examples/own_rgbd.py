"""Your own RGB-D capture: a PATH.npz with rgb (H×W×3 uint8), depth (H×W metres, NaN or 0 unknown) and K (3×3)."""
import sys

import numpy as np

from fusionservo.data.dataset import generate
from fusionservo.data.mesh_scene import MeshScene
from fusionservo.loop.servo import LoopSettings, run_servo


def save_capture(path, rgb, depth, K):
    """Writes what a depth camera gave you in the format MeshScene.load reads."""
    np.savez(path, rgb=np.asarray(rgb, np.uint8), depth=np.asarray(depth, np.float32), K=np.asarray(K, np.float64))


def main(capture, out="runs/my-capture", size=227, n_images=600, episodes=10, steps=500):
    scene = MeshScene.load(capture, size)                           # a textured mesh, seen through the capture's camera
    view = scene.render_rgbd(scene.reference_pose)                  # .rgb, .depth (m, NaN: nothing), .mask
    print(f"depth {np.nanmin(view.depth):.3f}–{np.nanmax(view.depth):.3f} m")
    data = generate(f"{out}/data", scene, n=n_images, seed=0)       # then maps, train, export as for a photograph
    report = run_servo(scene, ["pbvs", "ibvs"], f"{out}/servo", episodes=episodes, settings=LoopSettings(max_steps=steps))
    print({name: agg["success_rate"] for name, agg in report["aggregate"].items()}, data.root)
    return report


if __name__ == "__main__":
    main(sys.argv[1])
