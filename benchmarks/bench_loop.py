"""Loop speed and memory for the fig7 configuration, batch-first.

    python benchmarks/bench_loop.py --batch 1024 --steps 45000 --dtype float32 [--device cuda]
    python benchmarks/bench_loop.py --table            # B = 1, 16, 256, 1024, 4096 x float32, float64

Each measurement prints one JSON line: batch, steps, dtype, device, wall_s, config_steps_per_s
(members x samples per second of loop time) and peak_rss_mb. ``--table`` runs every point in a
fresh process so that peak memory is that point's own. Members differ in their adaptation gain
(``--vary gamma``), their RBF centres (``--vary seed``), or not at all.
"""

import argparse
import json
import resource
import subprocess
import sys
import time

import torch
from hydra import compose, initialize_config_dir

from nnaug.app import DTYPES, build_loop, config_dir
from nnaug.batch import apply


def measure(batch: int, steps: int, dtype: str, device: str, vary: str, record_every: int, script: bool,
            t0: float = 0.0) -> dict:
    overrides = ["experiment=fig7", f"sim.dtype={dtype}", f"sim.device={device}"]
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    columns = {"update_law.gamma": [50.0 + 100.0 * b / max(batch - 1, 1) for b in range(batch)]} if vary == "gamma" \
        else {"seed": list(range(batch))} if vary == "seed" else {}
    cfg = apply(cfg, columns)
    torch.set_num_threads(cfg.sim.threads)
    loop = build_loop(cfg)
    loop.script = script
    scenario = __import__("hydra.utils", fromlist=["instantiate"]).instantiate(cfg.scenario)
    k0 = round(t0 / cfg.sim.dt)
    t = scenario.grid(cfg.sim.dt, cfg.sim.t_final)[k0:k0 + steps]
    s = scenario.signals(t)
    if device == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    traj = loop.run(t, s["y_c"], s["V_d"], s["linear_on"], s["adaptive_on"], batch=batch, record_every=record_every)
    if device == "cuda":
        torch.cuda.synchronize()
    wall = time.perf_counter() - start
    out = {"bench": "loop", "batch": batch, "steps": len(t), "dtype": dtype, "device": device, "vary": vary,
           "record_every": record_every, "script": script, "t0": t0, "wall_s": round(wall, 4),
           "config_steps_per_s": round(batch * len(t) / wall), "us_per_step": round(1e6 * wall / len(t), 2),
           "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
           "status_ok": traj.status.count("ok"), "threads": torch.get_num_threads()}
    if device == "cuda":
        out["peak_cuda_mb"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--steps", type=int, default=45000)
    parser.add_argument("--dtype", choices=sorted(DTYPES), default="float64")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--vary", choices=["gamma", "seed", "none"], default="gamma")
    parser.add_argument("--record-every", type=int, default=10)
    parser.add_argument("--script", type=int, default=1, help="1: TorchScript stepper, 0: plain Python")
    parser.add_argument("--t0", type=float, default=0.0, help="start at this time of fig7 (14: adaptive on)")
    parser.add_argument("--table", action="store_true", help="the README's scaling table, one process a point")
    parser.add_argument("--batches", default="1,16,256,1024,4096")
    args = parser.parse_args()
    if not args.table:
        print(json.dumps(measure(args.batch, args.steps, args.dtype, args.device, args.vary, args.record_every,
                                 bool(args.script), args.t0)), flush=True)
        return
    for dtype in ("float32", "float64"):
        for batch in (int(b) for b in args.batches.split(",")):
            cmd = [sys.executable, __file__, "--batch", str(batch), "--steps", str(args.steps), "--dtype", dtype,
                   "--device", args.device, "--vary", args.vary, "--record-every", str(args.record_every),
                   "--t0", str(args.t0)]
            subprocess.run(cmd, check=True)


if __name__ == "__main__":
    main()
