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

from nnaug.run.pipeline import torch_threads

from common import build, window


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--no-command", action="store_true", help="skip timing the whole nnaug command")
    parser.add_argument("--engine", default="native", help="sim.engine of the loop")
    args = parser.parse_args()

    p, sim = build([f"sim.engine={args.engine}"])
    with torch_threads(p.c, 1):
        for adaptive in (True, False):
            schedule = window(p, adaptive=adaptive)
            walls = []
            for _ in range(args.repeat):
                start = time.perf_counter()
                sim.run(schedule)
                walls.append(time.perf_counter() - start)
            steps = len(schedule.t)
            print(json.dumps({"bench": "fig7_loop", "adaptive": adaptive, "engine": args.engine, "steps": steps,
                              "loop_s_median": statistics.median(walls), "loop_s_min": min(walls),
                              "loop_s_first": walls[0], "us_per_step": 1e6 * statistics.median(walls) / steps}))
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
