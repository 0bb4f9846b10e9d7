"""The ``nnaug`` command: one Hydra run of an experiment, written to its run directory."""

from __future__ import annotations

import math
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from nnaug import metrics as M
from nnaug.loop import AugmentedLoop, Trajectory
from nnaug.output import save_json, save_trajectory
from nnaug.plots import response_figure, save_figure
from nnaug.tblog import log_trajectory, open_writer

OmegaConf.register_new_resolver("deg", math.radians, replace=True)

DTYPES = {"float64": torch.float64, "float32": torch.float32}


def config_dir() -> str:
    """The configs shipped in the package, or those of a source checkout."""
    here = Path(__file__).resolve().parent
    for path in (here / "configs", here.parent / "configs"):
        if (path / "config.yaml").is_file():
            return str(path)
    raise FileNotFoundError(f"no configs/config.yaml next to {here}")


def build_loop(cfg: DictConfig) -> AugmentedLoop:
    """Instantiate every block of the configuration and compose the loop."""
    features = instantiate(cfg.features)
    loop = AugmentedLoop(
        plant=instantiate(cfg.plant), model=instantiate(cfg.model), controller=instantiate(cfg.controller),
        compensator=instantiate(cfg.compensator), spr=instantiate(cfg.spr), features=features,
        approximator=instantiate(cfg.approximator, n_eta=features.n_eta), update_law=instantiate(cfg.update_law),
        dt=cfg.sim.dt, realign=cfg.adaptive.realign,
    )
    return loop.to(device=cfg.sim.device, dtype=DTYPES[cfg.sim.dtype])


def simulate(cfg: DictConfig, loop: AugmentedLoop, adaptive: bool) -> tuple[Trajectory, float]:
    """Run the scenario once; returns the trajectory and the loop's wall time (s)."""
    scenario = instantiate(cfg.scenario)
    t = scenario.grid(cfg.sim.dt, cfg.sim.t_final)
    s = scenario.signals(t, adaptive=adaptive)
    start = time.perf_counter()
    traj = loop.run(t, s["y_c"], s["V_d"], s["linear_on"], s["adaptive_on"])
    return traj, time.perf_counter() - start


def member(sig: dict[str, np.ndarray], b: int = 0) -> dict[str, np.ndarray]:
    """Signals of one batch member as (T,) arrays."""
    return {k: (v if v.ndim == 1 else v[b]) for k, v in sig.items()}


def run(cfg: DictConfig, run_dir: Path) -> dict:
    """Simulate the configured experiment and write everything into ``run_dir``; returns the metrics."""
    if cfg.sim.threads:
        torch.set_num_threads(int(cfg.sim.threads))
    loop = build_loop(cfg)
    scenario = instantiate(cfg.scenario)
    freqs = list(cfg.metrics.frequencies)
    writer = open_writer(run_dir)
    try:
        traj, wall = simulate(cfg, loop, adaptive=cfg.adaptive.enabled)
        sig = member(traj.signals)
        save_trajectory(run_dir / "trajectory.npz", traj.signals)
        result = {"experiment": cfg.name, "status": traj.status[0], "t_diverged": traj.t_diverged[0],
                  "loop_wall_s": wall, "w_norm_final": float(sig["w_norm"][-1]),
                  "phases": M.run_metrics(sig, scenario.phases, freqs)}
        base = None
        if cfg.adaptive.enabled and cfg.baseline:
            base_traj, _ = simulate(cfg, loop, adaptive=False)
            base = member(base_traj.signals)
            save_trajectory(run_dir / "baseline.npz", base_traj.signals)
            result["baseline"] = M.run_metrics(base, scenario.phases, freqs)
            result["ratio"] = M.ratios(result["phases"], result["baseline"])
        save_json(run_dir / "metrics.json", result)
        log_trajectory(writer, sig, cfg.sim.dt, cfg.tensorboard.every)
        windows = scenario.adaptive_windows if cfg.adaptive.enabled else ()
        save_figure(response_figure(sig, base, f"{cfg.name}", windows), run_dir / "plots" / "response.png")
    finally:
        writer.close()
    return result


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="config")
def main(cfg: DictConfig) -> None:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    result = run(cfg, run_dir)
    print(f"{cfg.name}: status={result['status']} loop={result['loop_wall_s']:.2f}s -> {run_dir}")


if __name__ == "__main__":
    main()
