"""The ``nnaug`` command: one Hydra run of an experiment, written to its run directory; and
``nnaug-check``, the design checks of the same configuration alone.

Exit status: 0 when every run is ``ok``; 2 when a configuration is refused (a bad value, or a
failed hard design check); 3 when a run diverged; 130 when it was interrupted (SIGINT/SIGTERM).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import signal
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from nnaug import batch, callbacks
from nnaug import metrics as M
from nnaug.checks import DesignError, design_checks, enforce, report, table
from nnaug.claims import summary_line
from nnaug.design import error_base
from nnaug.loop import AugmentedLoop, Trajectory
from nnaug.output import save_json, save_trajectory
from nnaug.plots import error_figure, response_figure, save_figure
from nnaug.tblog import layout, log_hparams, log_images, log_trajectory, log_weights, open_writer
from nnaug.validate import ConfigError, validate

OmegaConf.register_new_resolver("deg", math.radians, replace=True)

log = logging.getLogger(__name__)

DTYPES = {"float64": torch.float64, "float32": torch.float32}
#: exit status of the command by the status of its runs (the worst run decides)
EXIT_STATUS = {"ok": 0, ConfigError.status: 2, DesignError.status: 2, "diverged": 3, "interrupted": 130}
#: with ``sim.threads`` null, a batch of this many members or more runs on every core, a smaller one
#: on one thread (``bench_loop.py --threads``: 16 members 24 % slower on two threads, 1024 members
#: 28 % faster)
ALL_CORES_FROM = 512
#: wall time (s) before a run shows its progress bar: short runs stay quiet
PROGRESS_DELAY = 2.0


def config_dir() -> str:
    """The configs shipped in the package, or those of a source checkout."""
    here = Path(__file__).resolve().parent
    for path in (here / "configs", here.parent / "configs"):
        if (path / "config.yaml").is_file():
            return str(path)
    raise FileNotFoundError(f"no configs/config.yaml next to {here}")


def torch_threads(cfg: DictConfig, n_members: int) -> int:
    """``sim.threads`` (0: leave torch's setting), or for null one thread below :data:`ALL_CORES_FROM`
    members and every core from there."""
    if cfg.sim.threads is not None:
        return int(cfg.sim.threads)
    return 1 if n_members < ALL_CORES_FROM else os.cpu_count() or 1


def build_loop(cfg: DictConfig) -> AugmentedLoop:
    """Instantiate every block of the configuration and compose the loop."""
    features = instantiate(cfg.features)
    loop = AugmentedLoop(
        plant=instantiate(cfg.plant), model=instantiate(cfg.model), controller=instantiate(cfg.controller),
        compensator=instantiate(cfg.compensator), spr=instantiate(cfg.spr), features=features,
        approximator=instantiate(cfg.approximator, n_eta=features.n_eta), update_law=instantiate(cfg.update_law),
        dt=cfg.sim.dt, realign=cfg.adaptive.realign, limit=cfg.actuator.limit, hedge=cfg.hedge.enabled,
    )
    return loop.to(device=cfg.sim.device, dtype=DTYPES[cfg.sim.dtype])


def simulate(cfg: DictConfig, loop: AugmentedLoop, adaptive: bool, weights_every: int = 0,
             progress=None, stop=None, columns: dict | None = None) -> tuple[Trajectory, float]:
    """Run the scenario once; returns the trajectory and the loop's wall time (s).

    ``weights_every``, ``progress`` and ``stop`` go to :meth:`AugmentedLoop.run`, with the
    divergence bound ``sim.divergence_bound`` (null: none), ``sim.record_every``, and the batch
    of ``sim.batch`` members (``columns``: per-member values, :mod:`nnaug.batch`).
    """
    scenario = instantiate(cfg.scenario)
    t = scenario.grid(cfg.sim.dt, cfg.sim.t_final)
    s = scenario.signals(t, adaptive=adaptive)
    gain = (columns or {}).get("disturbance_gain")
    start = time.perf_counter()
    bound = cfg.sim.divergence_bound
    traj = loop.run(t, s["y_c"], s["V_d"], s["linear_on"], s["adaptive_on"], batch=int(cfg.sim.batch),
                    record_every=int(cfg.sim.record_every), weights_every=weights_every, progress=progress,
                    divergence_bound=math.inf if bound is None else float(bound), stop=stop,
                    V_d_gain=None if gain is None else torch.tensor(gain, dtype=torch.float64))
    return traj, time.perf_counter() - start


@contextlib.contextmanager
def progress_bar(cfg: DictConfig, desc: str):
    """A tqdm bar over simulated time, shown once a run has taken :data:`PROGRESS_DELAY` s and only
    when stderr is a terminal; yields the ``progress(k_done, T)`` callback of the loop."""
    fmt = "{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s simulated [{elapsed}<{remaining}]"
    with tqdm(total=float(cfg.sim.t_final), desc=desc, bar_format=fmt, disable=None, delay=PROGRESS_DELAY,
              leave=False) as bar:
        yield lambda k_done, T: bar.update(k_done * cfg.sim.dt - bar.n)


def member(sig: dict[str, np.ndarray], b: int = 0) -> dict[str, np.ndarray]:
    """Signals of one batch member as (T,) arrays."""
    return {k: (v if v.ndim == 1 else v[b]) for k, v in sig.items()}


def check_design(cfg: DictConfig) -> list:
    """The design checks (:mod:`nnaug.checks`) of the configured blocks, for the error dynamics the
    compensator was designed for (``compensator.model``: the model's, else :math:`s^r`)."""
    base_model = OmegaConf.select(cfg, "compensator.model", default=None)
    base = None if base_model is None else error_base(cfg.checks.r, instantiate(base_model))
    return design_checks(instantiate(cfg.plant), instantiate(cfg.model), instantiate(cfg.controller),
                         instantiate(cfg.compensator), instantiate(cfg.spr), instantiate(cfg.scenario).disturbance,
                         r=cfg.checks.r, error_base=base)


def prepare(cfg: DictConfig, run_dir: Path) -> list:
    """Validate the configuration and check the design, before anything is simulated.

    The checks go to the log as a table and to ``checks.json``. Raises :class:`ConfigError` for a
    bad value and, with ``checks.strict``, :class:`DesignError` for a failed hard check.
    """
    validate(cfg)
    checks = check_design(cfg)
    save_json(run_dir / "checks.json", report(checks, cfg.checks.strict))
    log.info("design checks of %s:\n%s", cfg.name, table(checks))
    for c in checks:
        if c.status in ("warn", "FAIL"):
            log.warning("design check %s: %s: %s", c.status, c.name, c.detail)
    enforce(checks, cfg.checks.strict)
    return checks


def until(traj: Trajectory, t_end: float) -> Trajectory:
    """The samples of ``traj`` before ``t_end``, weight snapshots included."""
    sig = {k: v[..., :np.searchsorted(traj.signals["t"], t_end)] for k, v in traj.signals.items()}
    m = 0 if traj.weights is None else int(np.searchsorted(traj.weight_times, t_end))
    return replace(traj, signals=sig, weight_times=traj.weight_times[:m] if m else None,
                   weights={name: w[:m] for name, w in traj.weights.items()} if m else None)


def run(cfg: DictConfig, run_dir: Path, stop=None) -> dict:
    """Check the configuration, simulate the experiment and write everything into ``run_dir``;
    returns the metrics.

    Raises :class:`ConfigError` or :class:`DesignError` (see :func:`prepare`) before anything is
    simulated. A run that diverges keeps its samples before the divergence (``status:
    diverged``, ``t_diverged``); one that ``stop()`` cuts short keeps those so far (``status:
    interrupted``). Either way it writes its results, closes TensorBoard and skips the baseline.
    """
    prepare(cfg, run_dir)
    n_members, columns = batch.members(cfg)
    cfg = batch.apply(cfg, columns, n_members)
    if threads := torch_threads(cfg, n_members):
        torch.set_num_threads(threads)
    loop = build_loop(cfg)
    scenario = instantiate(cfg.scenario)
    freqs = list(cfg.metrics.frequencies)
    dt, tb = cfg.sim.dt, cfg.tensorboard
    writer = open_writer(run_dir)
    try:  # log as soon as there is something to log; the writer is closed on every exit path
        with progress_bar(cfg, cfg.name) as progress:
            weights_every = max(0, round(tb.weights_every / dt)) if cfg.adaptive.enabled else 0
            traj, wall = simulate(cfg, loop, adaptive=cfg.adaptive.enabled, weights_every=weights_every,
                                  progress=progress, stop=stop, columns=columns)
        members = None
        if n_members > 1:  # every member's metrics; the rest of the run reports the best one
            members = batch.member_table(traj.signals, traj.status, traj.t_diverged, columns, scenario.phases,
                                         freqs, cfg.batch.rank_by, cfg.batch.rank_phase, cfg.batch.best)
            best = members["best"][0]["member"] if members["best"] else 0
            traj = replace(traj, status=[traj.status[best]] if "ok" in traj.status else ["diverged"],
                           t_diverged=[traj.t_diverged[best]])
        if traj.status[0] == "diverged":
            traj, status = until(traj, traj.t_diverged[0]), "diverged"
        else:
            status = "ok" if len(traj.signals["t"]) == len(scenario.grid(dt, cfg.sim.t_final)) else "interrupted"
        sig = member(traj.signals, members["best"][0]["member"] if members and members["best"] else 0)
        n = len(sig["t"])
        save_trajectory(run_dir / "trajectory.npz", traj.signals)
        writer.add_custom_scalars(layout(len(traj.status)))
        log_trajectory(writer, traj.signals, dt, tb.every)
        if traj.weights is not None:
            log_weights(writer, traj.weight_times, traj.weights, dt)
        result = {"experiment": cfg.name, "status": status, "t_diverged": traj.t_diverged[0],
                  "t_end": float(sig["t"][-1]) if n else 0.0, "loop_wall_s": wall,
                  "w_norm_final": float(sig["w_norm"][-1]) if n else math.nan,
                  "phases": M.run_metrics(sig, scenario.phases, freqs)}
        if members:
            result.update(batch=n_members, best_member=members["best"][0]["member"] if members["best"] else None,
                          **members)
        base = None
        if status == "ok" and cfg.adaptive.enabled and cfg.baseline and n_members == 1:
            with progress_bar(cfg, f"{cfg.name} (linear controller alone)") as progress:
                base_traj, _ = simulate(cfg, loop, adaptive=False, progress=progress, stop=stop)
            if stop is not None and stop():  # the baseline is cut short: not written, the run is incomplete
                result["status"] = "interrupted"
            else:
                base = member(base_traj.signals)
                save_trajectory(run_dir / "baseline.npz", base_traj.signals)
                result["baseline"] = M.run_metrics(base, scenario.phases, freqs)
                result["ratio"] = M.ratios(result["phases"], result["baseline"])
        save_json(run_dir / "metrics.json", result)
        windows = scenario.adaptive_windows if cfg.adaptive.enabled else ()
        title = f"{cfg.name}: " + ("with and without the adaptive element" if base is not None else
                                    "with the adaptive element" if cfg.adaptive.enabled else
                                    "linear controller alone (adaptive element off)")
        paths = []
        for name, figure in (("response", response_figure), ("error", error_figure)) if n > 1 else ():
            paths.append(run_dir / "plots" / f"{name}.png")
            save_figure(figure(sig, base, title, windows, scenario.linear_on), paths[-1])
        log_images(writer, paths, step=round(float(sig["t"][-1]) / dt) if n else 0)
        log_hparams(writer, OmegaConf.to_container(cfg, resolve=True), result)
    finally:
        writer.close()
    return result


class StopOnSignal:
    """While a run is on, SIGINT and SIGTERM ask it to stop (``stop()`` turns true) instead of
    killing it: the loop ends after its current chunk of samples and the run writes what it has.
    A second signal interrupts at once. Signal handlers exist only in the main thread; elsewhere
    (a launcher's worker thread) this does nothing."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum: int | None = None
        self._previous: dict = {}

    def __call__(self) -> bool:
        return self.signum is not None

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        log.warning("%s: stopping after the current samples (again to interrupt at once)",
                    signal.Signals(signum).name)

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)


#: statuses of the jobs this process ran (a sweep runs several); the command exits by the worst
_statuses: list[str] = []


def _refused(cfg: DictConfig, run_dir: Path, err: ConfigError | DesignError, program: str, metrics: bool) -> None:
    """Report a refused configuration: one line on stderr, and the status in ``metrics.json``."""
    print(f"{program}: {err}", file=sys.stderr)
    if metrics:
        save_json(run_dir / "metrics.json", {"experiment": OmegaConf.select(cfg, "name", default=None,
                                                                            throw_on_resolution_failure=False),
                                             "status": err.status, "reason": str(err), "t_diverged": None})
    _statuses.append(err.status)


def _run_job(cfg: DictConfig) -> None:
    """One job of ``nnaug``. A refused, diverged or interrupted run returns normally (so that the
    other runs of a sweep go on) with its status recorded; an interrupt then ends the sweep."""
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    with StopOnSignal() as stop:
        try:
            result = run(cfg, run_dir, stop)
        except (ConfigError, DesignError) as err:
            _refused(cfg, run_dir, err, "nnaug", metrics=True)
            return
    _statuses.append(result["status"])
    print(f"{summary_line(result)} -> {run_dir}")
    if stop():
        raise KeyboardInterrupt


def _check_job(cfg: DictConfig) -> None:
    """One job of ``nnaug-check``: validation and design checks, nothing simulated."""
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        prepare(cfg, run_dir)
    except (ConfigError, DesignError) as err:
        _refused(cfg, run_dir, err, "nnaug-check", metrics=False)
        return
    _statuses.append("ok")


def _command(job, summarised: bool) -> None:
    """Run ``job`` under Hydra (argv: overrides), then exit with the worst status of its jobs: those
    run in this process and, if the jobs write metrics.json (``summarised``), those in the sweep's
    summary (a launcher runs them elsewhere; a run without metrics.json counts as failed, 1)."""
    _statuses.clear()
    callbacks.last_statuses.clear()
    try:
        hydra.main(version_base="1.3", config_path=config_dir(), config_name="config")(job)()
    except KeyboardInterrupt:
        sys.exit(EXIT_STATUS["interrupted"])
    statuses = [*_statuses, *(callbacks.last_statuses if summarised else [])]
    sys.exit(max((EXIT_STATUS.get(s, 1) for s in statuses), default=0))


def main() -> None:
    """``nnaug [overrides]``: run the configured experiment (or a sweep with ``-m``)."""
    _command(_run_job, summarised=True)


def check() -> None:
    """``nnaug-check [overrides]``: validate the configuration and run the design checks only."""
    _command(_check_job, summarised=False)


if __name__ == "__main__":
    main()
