"""Speed of the fig7 experiment: loop time of one run, wall time of the whole command, and its start-up.

    python benchmarks/bench_fig7.py [--repeat 3] [--no-command]

Prints one JSON line per figure. The start-up (``fig7_startup``) is the command's time to its first simulated
sample, measured as the whole command with a run of one sample and no outputs but metrics.json (imports,
configuration, validation, design checks, building and loading the loop); the first run
(``fig7_first_run``) is the whole command with an empty kernel cache, the native kernel's compilation included;
the import floor (``import_floor``) is a fresh interpreter importing only the libraries a run needs before its first
sample (torch, python-control, Hydra), the least any such command can take (``import_floor_paused``: the same with
the garbage collector paused and what they loaded frozen, as nnaug's commands load them); both give the full
collections made during the imports and their seconds (``gc_full``, ``gc_s``) and the seconds from the last
statement to the process's end (``exit_s``), its collections at exit most of them. The whole commands give the
seconds from their summary line to their end (``exit_s``) too. ``refusal`` is the whole command of answers
that come before any run (Hydra's refusal of an unknown key, ``--help``) and of nnaug's refusal of a value;
``figure`` the drawing and encoding of each of the run's two figures on fig7's trajectory, in this process.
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

import numpy as np
from omegaconf import OmegaConf

from nnaug.figures import error_figure, png, response_figure
from nnaug.run.pipeline import torch_threads

from common import build, window

#: the console script of this interpreter's environment (a virtual environment need not be activated)
NNAUG = shutil.which("nnaug", path=os.path.dirname(sys.executable)) or "nnaug"
#: the overrides that leave only the start-up of the command: one sample, no baseline, no plots or TensorBoard
STARTUP = ["sim.t_final=0.001", "baseline=false", "~sinks.plots", "~sinks.tensorboard"]


#: answers that come before any run (Hydra's refusal of an unknown key, ``--help``), and nnaug's refusal of a
#: value: the command and its exit status
REFUSALS = ((["nosuchkey=1"], 1), (["--help"], 0), (["experiment=fig7", "approximator.n_centers=-3"], 2))


def spread(seconds: list[float], key: str = "wall_s") -> dict[str, float]:
    """The median and least of ``seconds``, as ``<key>_median`` and ``<key>_min``."""
    return {f"{key}_median": statistics.median(seconds), f"{key}_min": min(seconds)}


def command_walls(args: list[str], repeat: int, fresh_cache: bool = False,
                  status: int = 0) -> tuple[list[float], list[float]]:
    """Wall times of ``nnaug *args``, each into a fresh directory, which must exit with ``status``, and the
    seconds from its summary line (``status=``) to its end where it prints one; with ``fresh_cache``, each with
    an empty ``$NNAUG_CACHE_DIR`` (the native kernel compiled in the run, as on a machine's first run)."""
    walls, exits = [], []
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as tmp:
            env = {**os.environ, "NNAUG_CACHE_DIR": os.path.join(tmp, "cache")} if fresh_cache else None
            start, summary = time.perf_counter(), None
            with subprocess.Popen([NNAUG, *args, f"hydra.run.dir={tmp}/run"], stdout=subprocess.PIPE, text=True,
                                  stderr=subprocess.DEVNULL if status else None, env=env) as proc:
                for line in proc.stdout:
                    if "status=" in line:
                        summary = time.perf_counter()
            end = time.perf_counter()
            walls.append(end - start)
            if summary is not None:
                exits.append(end - summary)
            if proc.returncode != status:
                raise SystemExit(f"nnaug {' '.join(args)}: exit status {proc.returncode}, not {status}")
    return walls, exits


def figure_walls(repeat: int) -> dict[str, list[float]]:
    """Seconds of drawing and encoding each figure of a fig7 run (:func:`nnaug.figures.png`, as the run's plots
    sink does), on the trajectory and baseline of one ``nnaug experiment=fig7``."""
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([NNAUG, "experiment=fig7", "~sinks.plots", "~sinks.tensorboard", f"hydra.run.dir={tmp}"],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        scenario = OmegaConf.load(os.path.join(tmp, ".hydra", "config.yaml")).scenario
        with np.load(os.path.join(tmp, "trajectory.npz")) as z, np.load(os.path.join(tmp, "baseline.npz")) as b:
            sig, base = dict(z), dict(b)
    walls = {}
    for name, figure in (("response", response_figure), ("error", error_figure)):
        walls[name] = []
        for _ in range(repeat):
            start = time.perf_counter()
            png(figure(sig, base, "fig7", list(scenario.adaptive_windows), scenario.linear_on))
            walls[name].append(time.perf_counter() - start)
    return walls


#: the libraries a run imports before its first sample, whatever nnaug does: the floor of its start-up; plainly,
#: and as nnaug's commands load them (the collector paused, what they loaded frozen: nnaug.run.process)
FLOOR = "import torch, control, hydra"
FLOORS = {"import_floor": FLOOR, "import_floor_paused": f"import gc; gc.disable(); {FLOOR}; gc.freeze(); gc.enable()"}
#: the floor's code in a fresh interpreter, timing its collections (gc.callbacks) and printing, last, their count
#: (full ones) and seconds and the wall clock at its end
PROBE = """
import gc, json, time
full, spent = [0], [0.0]
def probe(phase, info):
    if phase == "start":
        spent[0] -= time.perf_counter()
    else:
        spent[0] += time.perf_counter()
        full[0] += info["generation"] == 2
gc.callbacks.append(probe)
{code}
gc.callbacks.remove(probe)
print(json.dumps({{"gc_full": full[0], "gc_s": spent[0], "end": time.time()}}))
"""


def floor_walls(code: str, repeat: int) -> dict[str, list[float]]:
    """Of a fresh interpreter running ``code`` (:data:`PROBE`): its wall time, the full collections made and
    their seconds, and the seconds from its last statement to its end."""
    out = {"wall_s": [], "gc_full": [], "gc_s": [], "exit_s": []}
    for _ in range(repeat):
        start = time.perf_counter()
        r = subprocess.run([sys.executable, "-c", PROBE.format(code=code)], check=True, capture_output=True, text=True)
        end, line = time.time(), json.loads(r.stdout.splitlines()[-1])
        out["wall_s"].append(time.perf_counter() - start)
        out["exit_s"].append(end - line["end"])
        out["gc_full"].append(line["gc_full"])
        out["gc_s"].append(line["gc_s"])
    return out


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
                              **spread(walls, "loop_s"), "loop_s_first": walls[0],
                              "us_per_step": 1e6 * statistics.median(walls) / steps}))
    if not args.no_command:
        for bench, extra, fresh in (("fig7_command", [], False), ("fig7_startup", STARTUP, False),
                                    ("fig7_first_run", [], True)):
            walls, exits = command_walls(["experiment=fig7", *extra], args.repeat, fresh)
            print(json.dumps({"bench": bench, "command": " ".join(["nnaug", "experiment=fig7", *extra]),
                              **spread(walls), **(spread(exits, "exit_s") if exits else {}),
                              "python": sys.version.split()[0]}))
        for refusal, status in REFUSALS:
            walls, _ = command_walls(refusal, args.repeat, status=status)
            print(json.dumps({"bench": "refusal", "command": " ".join(["nnaug", *refusal]), "exit_status": status,
                              **spread(walls)}))
        for name, walls in figure_walls(args.repeat).items():
            print(json.dumps({"bench": "figure", "figure": name, **spread(walls, "s")}))
        for bench, code in FLOORS.items():
            measured = floor_walls(code, args.repeat)
            print(json.dumps({"bench": bench, "command": f"python -c '{code}'",
                              **{k: v for key, values in measured.items() for k, v in spread(values, key).items()}}))

if __name__ == "__main__":
    main()
