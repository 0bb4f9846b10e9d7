"""Speed of the fig7 experiment: loop time of one run, wall time of the whole command, and its start-up.

    python benchmarks/bench_fig7.py [--repeat 3] [--no-command]

Prints one JSON line per figure. The start-up (``fig7_startup``) is the command's time to its first simulated
sample, measured as the whole command with a run of one sample and no outputs but metrics.json (imports,
configuration, validation, design checks, building and loading the loop); the first run
(``fig7_first_run``) is the whole command with an empty kernel cache, the native kernel's compilation included;
the import floor (``import_floor``) is a fresh interpreter importing only the libraries a run needs before its first
sample (torch, python-control, Hydra), the least any such command can take.
"""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

from nnaug.run.pipeline import torch_threads

from common import build, window

#: the console script of this interpreter's environment (a virtual environment need not be activated)
NNAUG = shutil.which("nnaug", path=os.path.dirname(sys.executable)) or "nnaug"
#: the overrides that leave only the start-up of the command: one sample, no baseline, no plots or TensorBoard
STARTUP = ["sim.t_final=0.001", "baseline=false", "~sinks.plots", "~sinks.tensorboard"]


def command_walls(extra: list[str], repeat: int, fresh_cache: bool = False) -> list[float]:
    """Wall times of ``nnaug experiment=fig7 *extra``, each into a fresh directory; with ``fresh_cache``, each with
    an empty ``$NNAUG_CACHE_DIR`` (the native kernel compiled in the run, as on a machine's first run)."""
    walls = []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as tmp:
            env = {**os.environ, "NNAUG_CACHE_DIR": os.path.join(tmp, "cache")} if fresh_cache else None
            start = time.perf_counter()
            subprocess.run([NNAUG, "experiment=fig7", *extra, f"hydra.run.dir={tmp}/run"], check=True,
                           stdout=subprocess.DEVNULL, env=env)
            walls.append(time.perf_counter() - start)
    return walls


#: the libraries a run imports before its first sample, whatever nnaug does: the floor of its start-up
FLOOR = "import torch, control, hydra"


def import_walls(repeat: int) -> list[float]:
    """Wall times of a fresh interpreter importing :data:`FLOOR`."""
    walls = []
    for _ in range(repeat):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", FLOOR], check=True)
        walls.append(time.perf_counter() - start)
    return walls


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
        for bench, extra, fresh in (("fig7_command", [], False), ("fig7_startup", STARTUP, False),
                                    ("fig7_first_run", [], True)):
            walls = command_walls(extra, args.repeat, fresh)
            print(json.dumps({"bench": bench, "command": " ".join(["nnaug", "experiment=fig7", *extra]),
                              "wall_s_median": statistics.median(walls), "wall_s_min": min(walls),
                              "python": sys.version.split()[0]}))
        walls = import_walls(args.repeat)
        print(json.dumps({"bench": "import_floor", "command": f"python -c '{FLOOR}'",
                          "wall_s_median": statistics.median(walls), "wall_s_min": min(walls)}))


if __name__ == "__main__":
    main()
