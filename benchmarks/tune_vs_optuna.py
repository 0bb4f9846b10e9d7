"""nnaug-tune (gradient descent through the smoothed loop) against Hydra's Optuna sweeper (TPE, black box) on the
same parameters, ensemble and cost: the best cost on the true loop against the member-seconds simulated.

    python benchmarks/tune_vs_optuna.py [--iterations 30] [--trials 60] [--seeds 0 1 2] [--out DIR] [overrides]

Both run ``nnaug-tune``'s configuration (configs/tune.yaml, with the ``overrides``): (a) ``nnaug-tune`` with
``tune.iterations`` steps; (b) ``nnaug-tune -m hydra/sweeper=optuna tune.iterations=0``, each trial one run of
the true loop whose cost is the trial's value, each tuned parameter searched log-uniformly over [nominal/10,
nominal*10], once for each TPE seed of ``--seeds``. Budget in member-seconds (members x simulated seconds): an
Optuna trial is B t1 (the true loop up to the window's end, forward only); nnaug-tune is B k_s dt once (the loop
before the element's first switch-on, which no tuned parameter changes), then 2 B (t1 - k_s dt) per iteration
(the differentiable part, forward and backward counted twice; B (t1 - k_s dt) for a step rejected as a jump),
and each of its points adds the one run of the true loop, B t1, that gives its cost (every iterate's true cost
is measured, off budget, to draw the curve). Requires the ``tune`` extra.

Prints one JSON line per iterate and trial, then a summary line per Optuna seed; writes
``DIR/tune_vs_optuna.png`` and ``DIR/tune_vs_optuna.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from matplotlib.figure import Figure

from nnaug.figures import png
from nnaug.run.config import config_dir, register_resolvers
from nnaug.tune.problem import Problem

ROOT = Path(__file__).resolve().parents[1]


def console(name: str) -> list[str]:
    exe = Path(sys.executable).with_name(name)
    return [str(exe)] if exe.exists() else [sys.executable, "-c", "from nnaug.cli import tune; tune()"]


def run(args: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run([*console("nnaug-tune"), *args], check=True, cwd=ROOT, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def best_so_far(costs: list[float]) -> list[float]:
    out, best = [], math.inf
    for c in costs:
        best = min(best, c) if math.isfinite(c) else best
        out.append(best)
    return out


def nnaug_tune(out: Path, overrides: list[str], iterations: int) -> list[dict]:
    """nnaug-tune's iterates, each with its cost on the true loop (measured here) and member-seconds."""
    wall = run([*overrides, f"tune.iterations={iterations}", f"hydra.run.dir={out / 'nnaug_tune'}"])
    metrics = json.loads((out / "nnaug_tune" / "metrics.json").read_text())
    register_resolvers()
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        problem = Problem(compose("tune", overrides))
    evaluation = problem.batch * problem.t1
    rows = []
    for it in metrics["iterates"]:
        _, cost = problem.evaluate(it["values"])
        rows.append({"method": "nnaug-tune", "step": it["i"], "member_seconds": it["member_seconds"] + evaluation,
                     "cost": float(cost.J), "smoothed_cost": it["J"], "values": it["values"]})
    rows[-1]["wall_s"] = wall
    return rows


def optuna(out: Path, overrides: list[str], trials: int, seed: int) -> list[dict]:
    """The Optuna sweeper's trials, in order, each with its cost (the true loop) and the member-seconds so far."""
    register_resolvers()
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        problem = Problem(compose("tune", overrides))
    space = [f"{k}=tag(log, interval({v / 10:g}, {v * 10:g}))" for k, v in problem.nominal.items()]
    wall = run(["-m", "hydra/sweeper=optuna", f"hydra.sweeper.n_trials={trials}", f"hydra.sweeper.sampler.seed={seed}",
                *overrides, *space, "tune.iterations=0", "tune.plots=false",
                f"hydra.sweep.dir={out / f'optuna_{seed}'}"])
    per_trial = problem.batch * problem.t1
    rows = []
    for n in range(trials):
        metrics = json.loads((out / f"optuna_{seed}" / str(n) / "metrics.json").read_text())
        cost = metrics["true_loop"]["tuned"]["J"] if metrics["status"] == "ok" else math.inf
        rows.append({"method": "optuna", "seed": seed, "step": n, "member_seconds": (n + 1) * per_trial, "cost": cost,
                     "values": metrics.get("tuned_values")})
    rows[-1]["wall_s"] = wall
    return rows


def reach(rows: list[dict], target: float) -> float | None:
    """Member-seconds at which the best cost of ``rows`` first reaches ``target``."""
    for row in rows:
        if row["best_cost"] <= target:
            return row["member_seconds"]
    return None


def figure(tune_rows: list[dict], optuna_runs: dict[int, list[dict]]) -> Figure:
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    ax.step([r["member_seconds"] for r in tune_rows], [r["best_cost"] for r in tune_rows], "o-", where="post", ms=3,
            label="nnaug-tune (Adam, autograd)", zorder=3)
    for seed, rows in optuna_runs.items():
        ax.step([r["member_seconds"] for r in rows], [r["best_cost"] for r in rows], "s-", where="post", ms=2,
                alpha=0.7, label=f"Optuna sweeper (TPE), seed {seed}")
    ax.axhline(tune_rows[0]["cost"], color="0.3", ls=":", lw=0.9, label="nominal values")
    ax.set_xscale("log")
    ax.set_xlabel("member-seconds simulated")
    ax.set_ylabel("best cost J so far, true loop")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def summary(tune_rows: list[dict], optuna_rows: list[dict], overrides: list[str]) -> dict:
    """One Optuna run against nnaug-tune: each one's best, and the member-seconds each took to reach the other's."""
    o_best, t_best = optuna_rows[-1]["best_cost"], tune_rows[-1]["best_cost"]
    t_at, o_at = reach(tune_rows, o_best), reach(optuna_rows, t_best)
    budget = tune_rows[-1]["member_seconds"]
    return {"bench": "tune_vs_optuna_summary", "seed": optuna_rows[0]["seed"], "nominal_cost": tune_rows[0]["cost"],
            "optuna_best_cost": o_best, "optuna_member_seconds_to_best": reach(optuna_rows, o_best),
            "optuna_member_seconds_total": optuna_rows[-1]["member_seconds"],
            "optuna_wall_s": optuna_rows[-1]["wall_s"], "optuna_best_cost_at_nnaug_tune_budget": min(
                (r["best_cost"] for r in optuna_rows if r["member_seconds"] <= budget), default=None),
            "optuna_member_seconds_to_nnaug_tune_best": o_at,
            "nnaug_tune_best_cost": t_best, "nnaug_tune_member_seconds_total": budget,
            "nnaug_tune_wall_s": tune_rows[-1]["wall_s"], "nnaug_tune_member_seconds_to_optuna_best": t_at,
            "ratio_to_optuna_best": None if t_at is None else t_at / reach(optuna_rows, o_best),
            "overrides": overrides}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=30)
    parser.add_argument("--trials", type=int, default=60)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="the TPE sampler's seeds")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "tune_vs_optuna")
    parser.add_argument("overrides", nargs="*", help="overrides of configs/tune.yaml, for both")
    args = parser.parse_args()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    tune_rows = nnaug_tune(args.out, args.overrides, args.iterations)
    optuna_runs = {seed: optuna(args.out, args.overrides, args.trials, seed) for seed in args.seeds}
    lines = []
    for rows in (tune_rows, *optuna_runs.values()):
        for row, best in zip(rows, best_so_far([r["cost"] for r in rows])):
            row["best_cost"] = best
            lines.append({"bench": "tune_vs_optuna", **row})
    lines += [summary(tune_rows, rows, args.overrides) for rows in optuna_runs.values()]
    with open(args.out / "tune_vs_optuna.jsonl", "w") as f:
        for line in lines:
            print(json.dumps(line))
            f.write(json.dumps(line) + "\n")
    (args.out / "tune_vs_optuna.png").write_bytes(png(figure(tune_rows, optuna_runs)))


if __name__ == "__main__":
    main()
