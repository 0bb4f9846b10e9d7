"""Wall time of the paper's full reproduction, ``nnaug-reproduce --out <folder>`` (every experiment at its full
length, the report and its figures), each into a fresh folder.

    python benchmarks/bench_reproduce.py [--repeat 1]

Prints one JSON line: the median and least wall time over ``--repeat`` runs.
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

#: the console script of this interpreter's environment (a virtual environment need not be activated)
REPRODUCE = shutil.which("nnaug-reproduce", path=os.path.dirname(sys.executable)) or "nnaug-reproduce"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args()
    walls = []
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            subprocess.run([REPRODUCE, "--out", tmp], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            walls.append(time.perf_counter() - start)
    print(json.dumps({"bench": "reproduce", "command": "nnaug-reproduce --out <folder>",
                      "wall_s_median": round(statistics.median(walls), 2), "wall_s_min": round(min(walls), 2)}))


if __name__ == "__main__":
    main()
