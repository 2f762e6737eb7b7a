"""Your own photograph: the same pipeline on any image file (it is laid on a plane under the camera)."""
import sys

from fusionservo.data.dataset import generate
from fusionservo.data.scene import Scene
from fusionservo.loop.photometric import PhotometricServo
from fusionservo.loop.servo import LoopSettings, run_servo
from fusionservo.maps import MapSpec, compute_maps


def main(photo, out="runs/my-photo", size=227, n_images=600, episodes=10, steps=500):
    scene = Scene.load(photo, size)                                 # resized and cropped to size×size
    data = generate(f"{out}/data", scene, n=n_images, seed=0)
    compute_maps(data, MapSpec("surf"))                             # data/maps/surf/: train with maps=["surf"]
    # Two classical controllers as a first check that the photograph has texture to servo on.
    report = run_servo(scene, ["pbvs", PhotometricServo.for_scene(scene)], f"{out}/servo", episodes=episodes,
                       settings=LoopSettings(max_steps=steps))
    print({name: agg["success_rate"] for name, agg in report["aggregate"].items()})
    return report


if __name__ == "__main__":
    main(sys.argv[1])
