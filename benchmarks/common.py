"""The fig7 configuration built as a run builds it, for the benchmarks: ``build(overrides)`` gives the prepared
configuration and its simulator, ``window`` a window of its schedule."""

from __future__ import annotations

from hydra import compose, initialize_config_dir

from nnaug.run import pipeline
from nnaug.run.config import config_dir, register_resolvers
from nnaug.sim.driver import Schedule


def build(overrides=(), batch: int = 1, vary: str = "gamma"):
    """``(prepared, simulator)`` of fig7 with ``overrides``; a batch of ``batch`` members that differ in their
    adaptation gain (``vary="gamma"``: 50 to 150), their RBF centres (``"seed"``) or not at all (``"none"``)."""
    register_resolvers()
    spec = {"gamma": f"+batch.values={{update_law.gamma: 'linspace(50, 150, {batch})'}}",
            "seed": f"+batch.values={{seed: 'range(0, {batch})'}}",
            "none": f"+batch.values={{scenario.disturbance_gain: 'linspace(1, 1, {batch})'}}"}
    extra = [spec[vary]] if batch > 1 else []
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=fig7", *overrides, *extra])
    p = pipeline.prepare(cfg)
    return p, pipeline.simulator(p)


def window(p, t0: float = 0.0, steps: int | None = None, adaptive: bool = True) -> Schedule:
    """``steps`` samples of the run's schedule from ``t0`` (all to the end by default)."""
    full = Schedule.of(p.blocks.scenario, p.dt, p.c["sim"]["t_final"], adaptive)
    k0 = round(t0 / p.dt)
    return full.window(k0, len(full.t) - k0 if steps is None else steps)
