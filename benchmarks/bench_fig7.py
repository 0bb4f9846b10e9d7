"""Speed of the fig7 experiment: loop time of one run and wall time of the whole command.

    python benchmarks/bench_fig7.py [--repeat 3] [--no-command]

Prints one JSON line per figure.
"""

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time

import torch
from hydra import compose, initialize_config_dir

from nnaug.app import build_loop, config_dir, simulate, torch_threads


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--no-command", action="store_true", help="skip timing the whole nnaug command")
    parser.add_argument("--script", type=int, default=1, help="1: TorchScript stepper, 0: plain Python")
    args = parser.parse_args()

    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=fig7"])
    torch.set_num_threads(torch_threads(cfg, 1))
    loop = build_loop(cfg)
    loop.script = bool(args.script)
    steps = round(cfg.sim.t_final / cfg.sim.dt)
    for adaptive in (True, False):
        walls = [simulate(cfg, loop, adaptive=adaptive)[1] for _ in range(args.repeat)]
        print(json.dumps({"bench": "fig7_loop", "adaptive": adaptive, "script": bool(args.script), "steps": steps,
                          "loop_s_median": statistics.median(walls), "loop_s_min": min(walls), "loop_s_first": walls[0],
                          "us_per_step": 1e6 * statistics.median(walls) / steps}))
    if not args.no_command:
        walls = []
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as tmp:
                start = time.perf_counter()
                subprocess.run(["nnaug", "experiment=fig7", f"hydra.run.dir={tmp}"], check=True,
                               stdout=subprocess.DEVNULL)
                walls.append(time.perf_counter() - start)
        print(json.dumps({"bench": "fig7_command", "command": "nnaug experiment=fig7", "wall_s_median":
                          statistics.median(walls), "wall_s_min": min(walls), "python": sys.version.split()[0]}))


if __name__ == "__main__":
    main()
