"""GPU check: the loop on CUDA agrees with the CPU, and its speed for B up to 65 536.

    python benchmarks/gpu_check.py [--steps 4500] [--batches 1024,4096,16384,65536] [--device cuda]

Prints the JSON lines of ``bench_loop.py`` (one fresh process per point) after one line
comparing a short float64 run on CUDA with the same run on the CPU. Sized to finish in under
5 minutes on one H100/H200: every point simulates ``--steps`` samples of fig7 (default 4.5 s).
``--device cpu --steps 50 --batches 4`` runs the same script through on a machine without a GPU.
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from common import build, window


def agreement(steps: int, device: str) -> dict:
    """Max |y_device - y_cpu| over a short fig7 run of 8 members with different gains, float64."""
    ys = {}
    for name in ("cpu", device):
        p, sim = build([f"sim.device={name}"], batch=8)
        ys[name] = sim.run(window(p, 0.0, steps), 8).signals["y"]
    name = torch.cuda.get_device_name() if device == "cuda" else device
    return {"bench": "gpu_agreement", "steps": steps, "device": device, "device_name": name,
            "max_abs_dy": float(np.abs(ys[device] - ys["cpu"]).max())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=4500)
    parser.add_argument("--batches", default="1024,4096,16384,65536")
    parser.add_argument("--device", default="cuda", help="cpu: a dry run of the script without a GPU")
    args = parser.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        sys.exit("gpu_check: no CUDA device (--device cpu runs the script on the CPU)")
    print(json.dumps(agreement(min(args.steps, 20000), args.device)), flush=True)
    bench = Path(__file__).with_name("bench_loop.py")
    for dtype in ("float32", "float64"):
        for batch in args.batches.split(","):
            subprocess.run([sys.executable, str(bench), "--batch", batch, "--steps", str(args.steps), "--dtype", dtype,
                            "--device", args.device], check=True)


if __name__ == "__main__":
    main()
