"""``nnaug-reproduce --out DIR``: run every experiment of the paper that exists and write ``DIR/report.md``.

The experiments and claims are the tables of :mod:`nnaug.claims`. Each experiment is one ordinary
run (:func:`nnaug.app.run` on the configuration composed through Hydra's compose API, in this
process), written to ``DIR/runs/<name>/`` like any run directory; the report reads its figures
back from the run's ``metrics.json`` and puts the run's plots and metrics next to ``report.md``.
Exit status 0, or 1 when an experiment failed (it is in the report).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import time
from datetime import datetime, timezone
from importlib.metadata import version
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, OmegaConf

from nnaug import app
from nnaug.claims import CLAIMS, EXPERIMENTS, Claim, Experiment, fmt, in_unit, lookup, summary_line, unit

#: per-phase columns of an experiment's table: metric -> heading
COLUMNS = {"rms_y_ynom": "rms(y − y_nom)", "rms_y_yc": "rms(y − y_c)", "rms_ytilde": "rms(y_m − y)",
           "amp_y@": "amplitude of y at {w} rad/s", "max_abs_u": "max abs(u)"}


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def available(experiment: Experiment) -> bool:
    """Whether the experiment's config exists."""
    return (Path(app.config_dir()) / "experiment" / f"{experiment.config}.yaml").is_file()


def run_experiment(cfg: DictConfig, run_dir: Path) -> dict:
    """One run into a fresh ``run_dir``, its configuration saved as Hydra does; returns metrics.json."""
    shutil.rmtree(run_dir, ignore_errors=True)
    (run_dir / ".hydra").mkdir(parents=True)
    OmegaConf.save(cfg, run_dir / ".hydra" / "config.yaml")
    app.run(cfg, run_dir)
    return json.loads((run_dir / "metrics.json").read_text())


def reproduce(out: Path, runs: Path, overrides=(), experiments=EXPERIMENTS, claims=CLAIMS) -> dict[str, dict]:
    """Run the available ``experiments`` and write ``out/report.md`` with ``claims``; returns the
    metrics of each run by experiment name.

    An experiment whose config does not exist yet is not run; one that fails (a refused
    configuration, an error) is reported and the others go on.
    """
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    todo = [e for e in experiments if available(e)]
    results, walls, phases = {}, {}, {}
    skipped = {e.name: f"Not run: `configs/experiment/{e.config}.yaml` does not exist yet" for e in experiments
               if not available(e)}
    with initialize_config_dir(config_dir=app.config_dir(), version_base="1.3"):
        for i, exp in enumerate(todo, 1):
            t0 = time.perf_counter()
            try:
                cfg = compose("config", overrides=[f"experiment={exp.config}", *exp.overrides, *overrides])
                log(f"[{i}/{len(todo)}] {exp.name} ({exp.figure}): {cfg.sim.t_final:g} s simulated, "
                    f"with{'' if cfg.baseline and cfg.adaptive.enabled else 'out'} the linear-controller-alone run")
                run_dir = runs / exp.name
                result = run_experiment(cfg, run_dir)
            except Exception as err:  # noqa: BLE001 - reported in the report, and the exit status
                skipped[exp.name] = f"Failed: {type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"
                log(f"    {exp.name}: {skipped[exp.name]}")
                continue
            results[exp.name], walls[exp.name] = result, time.perf_counter() - t0
            phases[exp.name] = OmegaConf.to_container(cfg.scenario.phases, resolve=True)
            for png in sorted((run_dir / "plots").glob("*.png")):
                shutil.copyfile(png, out / f"{exp.name}_{png.name}")
            shutil.copyfile(run_dir / "metrics.json", out / f"{exp.name}_metrics.json")
            log(f"    {walls[exp.name]:.1f} s: {summary_line(result)}")
    total = time.perf_counter() - start
    (out / "report.md").write_text(render(experiments, claims, results, walls, phases, skipped, list(overrides),
                                          total))
    held = [c.holds(results) for c in claims if set(c.experiments) <= set(results)]
    log(f"{sum(h is True for h in held)} of {len(held)} claims hold ({total:.0f} s); report: {out / 'report.md'}")
    return results


def _threshold(claim: Claim) -> str:
    sign = "≤" if claim.op == "<=" else "≥"
    return f"{sign} {fmt(claim.threshold, claim.unit)}"


def _holds(claim: Claim, results: dict) -> str:
    if not set(claim.experiments) <= set(results):
        return "not run"
    return {True: "yes", False: "**no**", None: "n/a (not measured)"}[claim.holds(results)]


def _intervals(iv) -> str:
    iv = [iv] if len(iv) == 2 and not isinstance(iv[0], list) else iv
    return ", ".join(f"[{a:g}, {b:g})" for a, b in iv)


def _phase_table(result: dict, phases: dict) -> list[str]:
    """Per-phase metrics of a run, augmented and linear controller alone side by side."""
    metrics = list(next(iter(result["phases"].values())))
    heads = [COLUMNS["amp_y@"].format(w=m.split("@")[1]) if m.startswith("amp_y@") else COLUMNS.get(m, m)
             for m in metrics]
    alone = "baseline" in result
    cells = [h + (": augmented / alone" if alone else "") for h in heads]
    lines = ["| phase | interval (s) | " + " | ".join(cells) + " |", "|---" * (2 + len(metrics)) + "|"]
    for phase in result["phases"]:
        groups = ("phases", "baseline") if alone else ("phases",)
        row = [" / ".join(fmt(in_unit(lookup(result, (g, phase, m)), m), unit(m)) for g in groups) for m in metrics]
        lines.append(f"| {phase} | {_intervals(phases[phase])} | " + " | ".join(row) + " |")
    return lines


def _header(overrides: list, total: float) -> list[str]:
    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    config = f"the defaults, with `{' '.join(overrides)}`" if overrides else "the defaults"
    return [
        "# Reproducing Calise, Yang & Craig (2004) with nnaug",
        "",
        (f"Generated by `nnaug-reproduce` on {now}: nnaug {version('nnaug')}, torch {torch.__version__}, "
         f"Python {platform.python_version()}, {os.cpu_count()} CPUs; {total:.0f} s in all. Configuration: {config}."),
        "",
        ("Every figure below is read from the run's `metrics.json`, written by the same code (`nnaug.metrics`) as "
         "any `nnaug` run. Angles are in degrees. A figure is of the experiment's run, with the adaptive element "
         "unless the experiment turns it off, or of the *linear controller alone* (the same configuration with the "
         "element off) where it says so; `a / b` is a ratio."),
        "",
    ]


def _claims_table(experiments, claims, results: dict) -> list[str]:
    figure = {e.name: e.figure for e in experiments}
    lines = ["## Claims", "", "| # | paper | claim | measured figure | measured | threshold | holds |",
             "|---|---|---|---|---|---|---|"]
    for i, c in enumerate(claims, 1):
        value = fmt(c.measured(results), c.unit) if set(c.experiments) <= set(results) else "—"
        lines.append(f"| {i} | {figure[c.experiment]} | {c.text} | {c.describe()} | {value} | {_threshold(c)} | "
                     f"{_holds(c, results)} |")
    held = [c.holds(results) for c in claims if set(c.experiments) <= set(results)]
    return [*lines, "", f"**{sum(h is True for h in held)} of {len(held)} claims hold.**", ""]


def _experiment_section(e: Experiment, r: dict, wall: float, phases: dict) -> list[str]:
    status = r["status"] + (f" at t = {r['t_diverged']:g} s" if r["t_diverged"] is not None else "")
    summary = (f"{e.about}. Status: {status}; {wall:.1f} s wall (loop {r['loop_wall_s']:.2f} s); final weight "
               f"norm {lookup(r, ('w_norm_final',)):.3g}. Metrics: [{e.name}_metrics.json]({e.name}_metrics.json).")
    return [f"## {e.name} ({e.figure})", "", summary, "",
            f"![{e.name}: output and control]({e.name}_response.png)", "",
            f"![{e.name}: tracking error and weight norm]({e.name}_error.png)", "",
            *_phase_table(r, phases), ""]


def render(experiments, claims, results: dict, walls: dict, phases: dict, skipped: dict, overrides: list,
           total: float) -> str:
    """The report's markdown: the claims table, a section per experiment run, then those not run or
    failed (``skipped``: name -> why)."""
    lines = _header(overrides, total) + _claims_table(experiments, claims, results)
    for e in experiments:
        if e.name in results:
            lines += _experiment_section(e, results[e.name], walls[e.name], phases[e.name])
    if skipped:
        lines += ["## Not run or failed", ""]
        lines += [f"- **{e.name}** ({e.figure}): {e.about}. {skipped[e.name]}." for e in experiments
                  if e.name in skipped]
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="nnaug-reproduce", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="folder of report.md and its figures")
    parser.add_argument("--runs", type=Path, help="folder of the run directories (default: OUT/runs)")
    parser.add_argument("--only", nargs="+", metavar="NAME", choices=[e.name for e in EXPERIMENTS],
                        help="these experiments (and the claims on them) only")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides for every experiment, e.g. sim.t_final=5")
    args = parser.parse_args(argv)
    experiments = [e for e in EXPERIMENTS if not args.only or e.name in args.only]
    claims = [c for c in CLAIMS if set(c.experiments) <= {e.name for e in experiments}]
    results = reproduce(args.out, args.runs or args.out / "runs", args.overrides, experiments, claims)
    sys.exit(0 if len(results) == len([e for e in experiments if available(e)]) else 1)


if __name__ == "__main__":
    main()
