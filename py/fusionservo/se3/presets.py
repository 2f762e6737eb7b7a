"""The training presets of seed 002's pose network (plain data: the command line reads them
without importing torch)."""

PRESETS = {
    # ≤ 20 minutes per task on the 2-core CPU (issue 14); lr 3·10⁻⁴: at 10⁻³ one demonstration set in
    # three never left the plateau where the network predicts one rotation for every frame.
    "cpu": {"input_size": [64, 144], "width": 8, "levels": 4, "hidden": 128, "epochs": 30, "batch_size": 8,
            "lr": 3e-4, "pairs_per_epoch": 400},
    # The seed's 168×384 frames (cropped to 160×384 for four poolings) for a GPU.
    "paper": {"input_size": [160, 384], "width": 32, "levels": 4, "hidden": 256, "epochs": 200, "batch_size": 16,
              "lr": 1e-4, "pairs_per_epoch": None},
}
