"""Training on a GPU: the same config; "device" picks CUDA when torch sees one (mixed precision and channels-last then)."""
import json
import sys

from fusionservo.learn.train import train


def main(data, out="runs/gpu", epochs=10, device="auto", **overrides):
    config = {"data": data, "out": out, "preset": "servo", "maps": [], "epochs": epochs,
              "device": device,          # auto: cuda if available, else cpu; or force "cuda" / "cpu"
              "amp": "auto",             # bf16 autocast on CUDA; "off" for fp32 everywhere
              "batch_size": 256,         # per device: the global batch is this × the number of processes
              **overrides}
    run = train(config)
    print(json.loads((run / "config.json").read_text())["device"], run)
    return run


if __name__ == "__main__":
    main(sys.argv[1])
