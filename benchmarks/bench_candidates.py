"""torch's own engines for the fig7 loop, measured on the torch peer (``benchmarks/peers/torch_fig7.py``)
next to nnaug's native engine.

    python benchmarks/bench_candidates.py                          # every candidate
    python benchmarks/bench_candidates.py --candidates eager,scan --steps 1000

One JSON line per candidate: ``compile_s`` (the compilation of one whole fig7 run, float64, one member, in this
process, with an empty inductor cache), ``fig7_loop_s`` (the loop seconds of that run; eager's is extrapolated
from a window of ``--eager-steps`` samples with the element on, its costliest mode, ``extrapolated_from_steps``),
``config_steps_per_s`` (B = 1024 float32, ``--steps`` samples from 14 s, every 10th recorded, as
``bench_peers.py``), and ``max_rel_rms`` of the trajectory against nnaug's native engine over ``--check-steps``
samples from 14 s (float64). The candidates in ``--second-process`` are compiled again in a fresh process on the
same on-disk cache (``compile_s_second_process``, with its FX graph cache hits). A candidate that fails gives
its reason in one line (``failed``) instead of its figures.
"""

import argparse
import functools
import json
import os
import subprocess
import sys
import tempfile
import time

import bench_peers
import numpy as np
import torch
import torch_fig7  # benchmarks/peers: on the path that bench_peers, imported first, sets
from bench_peers import fig7_setup

from common import build, window

T0 = 14.0  # the windows start with the element on


def nnaug_window(t0: float, steps: int) -> dict[str, np.ndarray]:
    """nnaug's native engine over ``steps`` samples of fig7 from rest at ``t0``: one member, float64, every sample."""
    p, sim = build(["sim.dtype=float64", "sim.engine=native", "sim.record_every=1",
                    f"sim.t_final={t0 + steps * 1e-3:.6g}"])
    return {name: v[0] for name, v in sim.run(window(p, t0, steps), 1, 1).signals.items() if v.ndim == 2}


def max_rel_rms(prepare, reference: dict[str, np.ndarray], t0: float, steps: int) -> float:
    """The largest relative RMS over :data:`fig7_setup.SIGNALS` of the peer's window against ``reference``."""
    k0 = round(t0 / fig7_setup.DT)
    peer = prepare(fig7_setup.sampled_blocks(np.float64), fig7_setup.GAMMA,
                   *fig7_setup.scenario(fig7_setup.grid()[k0:k0 + steps]))()
    return max(float(np.sqrt(np.mean((peer[s][0] - reference[s]) ** 2) / np.mean(reference[s] ** 2)))
               for s in fig7_setup.SIGNALS)


def fig7_point(name: str, prepare, repeat: int, eager_steps: int) -> dict:
    """Compile and loop seconds of one whole fig7 run (eager: extrapolated from a window at :data:`T0`)."""
    if name == "eager":
        line = fig7_setup.measure(name, prepare, 1, eager_steps, T0, "float64", repeat, 1, None)
        return {"fig7_loop_s": round(line["loop_s"] * 45000 / line["steps"], 3),
                "extrapolated_from_steps": line["steps"], "compile_s": line["compile_s"]}
    line = fig7_setup.measure(name, prepare, 1, 45000, 0.0, "float64", repeat, 1, None)
    return {"fig7_loop_s": line["loop_s"], "compile_s": line["compile_s"]}


def candidate_line(name: str, args) -> dict:
    """Every figure of one candidate; where one fails, its reason in one line and the figures so far."""
    prepare, out = functools.partial(torch_fig7.prepare, candidate=name), {"candidate": name}
    try:
        out |= fig7_point(name, prepare, args.repeat, args.eager_steps)
        steps = min(args.steps, args.eager_steps) if name == "eager" else args.steps
        line = fig7_setup.measure(name, prepare, 1024, steps, T0, "float32", args.repeat, 10, 2)
        out |= {"config_steps_per_s": line["config_steps_per_s"], "loop_steps": steps,
                "compile_s_b1024_float32": line["compile_s"]}
        out["max_rel_rms"] = max_rel_rms(prepare, nnaug_window(T0, args.check_steps), T0, args.check_steps)
        if name in args.second_process.split(","):
            out |= second_process(name)
    except Exception as e:  # noqa: BLE001 (a failure is a figure too)
        reason = [line.strip() for line in str(e).splitlines() if line.strip()][:2]  # the op's message, its cause
        out["failed"] = f"{type(e).__name__}: {' | '.join(reason)}"[:300]
    return out


def compile_fig7(name: str) -> dict:
    """Compile seconds of ``name``'s whole fig7 run in this process, and the FX graph cache's hits and misses."""
    start = time.perf_counter()
    torch_fig7.prepare(fig7_setup.sampled_blocks(np.float64), fig7_setup.GAMMA,
                       *fig7_setup.scenario(fig7_setup.grid()), candidate=name)
    counters = torch._dynamo.utils.counters["inductor"]
    return {"compile_s_second_process": round(time.perf_counter() - start, 3),
            "fxgraph_cache_hit": counters["fxgraph_cache_hit"], "fxgraph_cache_miss": counters["fxgraph_cache_miss"]}


def second_process(name: str) -> dict:
    """:func:`compile_fig7` in a fresh process on this one's inductor cache."""
    out = subprocess.run([sys.executable, __file__, "--compile-only", name], capture_output=True, text=True,
                         check=True, timeout=600).stdout
    return json.loads(out.splitlines()[-1])


def nnaug_line(args) -> dict:
    """nnaug's native engine, measured as ``bench_peers.py`` measures it."""
    point = bench_peers.nnaug_point(1024, "float32", args.steps, args.repeat)
    return {"candidate": "nnaug_native", "fig7_loop_s": bench_peers.nnaug_fig7(args.repeat)["loop_s"],
            "config_steps_per_s": point["config_steps_per_s"], "loop_steps": args.steps, "threads": point["threads"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--candidates", default=",".join(torch_fig7.CANDIDATES))
    parser.add_argument("--steps", type=int, default=3000, help="samples of the B = 1024 window")
    parser.add_argument("--eager-steps", type=int, default=2000, help="samples of eager's windows")
    parser.add_argument("--check-steps", type=int, default=1000, help="samples compared with nnaug")
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--second-process", default="compile_chunk", help="candidates compiled again in a new process")
    parser.add_argument("--compile-only", metavar="CANDIDATE", help="print compile_fig7's line only (the new process)")
    args = parser.parse_args()
    if args.compile_only:
        print(json.dumps(compile_fig7(args.compile_only)), flush=True)
        return
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp(prefix="nnaug_inductor_")  # empty: compile_s is cold
    print(json.dumps({"bench": "candidates", **nnaug_line(args)}), flush=True)
    for name in args.candidates.split(","):
        print(json.dumps({"bench": "candidates", **candidate_line(name, args)}), flush=True)


if __name__ == "__main__":
    main()
