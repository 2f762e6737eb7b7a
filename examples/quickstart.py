"""Quickstart: generate a dataset, train a policy, export it, servo with it — from Python."""
from fusionservo.data.dataset import generate
from fusionservo.data.scene import Scene
from fusionservo.learn.export import export
from fusionservo.learn.train import train
from fusionservo.loop.servo import LoopSettings, PolicyController, run_servo
from fusionservo.policy import load_policy


def main(out="runs/quickstart", size=227, n_images=600, epochs=4, pairs=4000, input_size=96, episodes=10, steps=500):
    scene = Scene.load("builtin:coffee", size)                      # a photograph on a plane under the camera
    data = generate(f"{out}/data", scene, n=n_images, seed=0)       # views around the reference pose, labelled
    run = train({"data": str(data.root), "out": f"{out}/run", "preset": "servo", "maps": [], "epochs": epochs,
                 "train_pairs_per_epoch": pairs, "input_size": input_size})
    model = export(run, "onnx")                                     # RUN/export/model.onnx + its sidecar
    policy = PolicyController(load_policy(model), "policy", antisymmetric=True)
    report = run_servo(scene, ["pbvs", policy], f"{out}/servo", episodes=episodes, settings=LoopSettings(max_steps=steps))
    for name, agg in report["aggregate"].items():                   # success = within 1 cm and 1° of the goal
        print(f"{name}: success {agg['success_rate']:.2f}, median error {agg['median_final_translation_error_m']:.4f} m")
    return report


if __name__ == "__main__":
    main()
