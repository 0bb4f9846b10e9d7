"""Runs that fail: divergence (NaN/Inf or the state bound), interruption (SIGINT/SIGTERM), refused
configurations, sweeps that go on, and atomic results. The CLI is tested as a subprocess only."""

import csv
import json
import math
import os
import signal
import subprocess
from pathlib import Path

import control as ct
import numpy as np
import pytest
import torch

import nnaug.atomic
from nnaug.atomic import save_json, save_npz
from nnaug.plant import TorsionalPendulum
from nnaug.run import pipeline
from nnaug.run.status import RunRecord
from nnaug.sim.driver import CHUNK, Schedule
from nnaug.update_laws import SigmaModification

from helpers import DEADLINE, DT, Forked, console_script, finish, grid, make_loop, rounding, run, square_wave

#: the absurd gain of the issue, sampled as a real-time (forward Euler) implementation does
ABSURD = ["update_law.gamma=1e12", "update_law.integrator=euler"]


def load_run(run_dir: Path) -> tuple[dict, dict]:
    with np.load(run_dir / "trajectory.npz") as z:
        traj = {k: z[k] for k in z.files}
    return traj, json.loads((run_dir / "metrics.json").read_text())


def run_app(cfg, run_dir: Path, stopped: bool = False) -> dict:
    """The run of ``cfg`` into ``run_dir`` as the command runs it (its record, metrics.json from the start);
    ``stopped``: as if a signal had come before the loop started. Returns its result."""
    with RunRecord(run_dir, cfg.name) as record:
        if stopped:
            record.stop.signum = signal.SIGINT
        return pipeline.run(cfg, record)


def tb_scalars(run_dir: Path, tag: str = "signals/y") -> list:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    return acc.Scalars(tag)


# --- the loop -------------------------------------------------------------------------------------


def test_divergence_bound_on_the_state():
    """Open loop, a constant disturbance torque spins the frictionless chain up: the member diverges
    at the sample where the first state passes the bound, as the exact continuous response says."""
    plant = TorsionalPendulum(coulomb=0.0, stiction=0.0)
    loop = make_loop(plant=plant)
    t = grid(1.0)
    zero, one = torch.zeros_like(t), torch.ones_like(t)
    off = torch.zeros_like(t, dtype=torch.bool)
    schedule = Schedule(t, zero, one, off, off)
    assert loop.run(schedule).status == ["ok"]
    traj = loop.run(schedule, divergence_bound=1.0)
    assert traj.status == ["diverged"]
    sysc = plant.continuous()
    x = ct.forced_response(ct.ss(sysc.A, sysc.B[:, 1:2], np.eye(6), 0), t.numpy(), np.ones(len(t))).outputs
    first = float(t[np.flatnonzero(np.abs(x).max(0) > 1.0)[0]])  # the velocities, ~K_d/(3J) t
    assert 0.3 < first < 0.9
    assert abs(traj.t_diverged[0] - first) <= 2e-3  # a history row holds the state after its sample
    # the samples before it are those of the unbounded run
    n = int(np.searchsorted(traj.signals["t"], traj.t_diverged[0]))
    free = loop.run(schedule)
    np.testing.assert_array_equal(traj.signals["y"][0, :n], free.signals["y"][0, :n])


def test_diverged_member_is_masked_and_the_others_finish():
    """A batch with gains [100, 1e12] (Euler): the second member diverges, its samples from then on
    are NaN, and the first runs to the end exactly as it runs alone, over chunks (1000 samples) after
    the one in which the second diverged."""
    t = grid(2.5)
    y_c = square_wave(t, 0.35, 0.0, 10.0)
    pair = make_loop(update_law=SigmaModification.stack([SigmaModification(gamma=g, sigma=0.5, integrator="euler")
                                                         for g in (100.0, 1e12)]))
    sig, traj = run(pair, t, y_c, adaptive=True, batch=2, squeeze=False, weights_every=10)
    assert traj.status == ["ok", "diverged"] and traj.t_diverged[0] is None
    assert 0 < traj.t_diverged[1] < 0.1
    assert sig["y"].shape == (2, len(t))
    k = int(np.searchsorted(sig["t"], traj.t_diverged[1]))
    for name in ("y", "u", "nu_ad", "w_norm"):
        assert np.isnan(sig[name][1, k:]).all() and np.isfinite(sig[name][0]).all(), name
    for name in ("y", "u", "nu_ad"):  # the weights blow up a sample or two before the states they drive
        assert np.isfinite(sig[name][1, :k]).all(), name
    assert np.isnan(traj.weights["W"][traj.weight_times >= traj.t_diverged[1], 1]).all()
    alone, _ = run(make_loop(update_law=SigmaModification(gamma=100.0, sigma=0.5, integrator="euler")), t, y_c,
                   adaptive=True)
    np.testing.assert_allclose(sig["y"][0], alone["y"], rtol=1e-12, atol=rounding(alone["y"]))


def test_stop_ends_the_run_after_a_chunk():
    t = grid(2.5 * CHUNK * DT)  # three chunks: stopped after the second
    calls = []

    def stop():
        calls.append(1)
        return len(calls) >= 2

    loop = make_loop()
    lin, ad = torch.ones_like(t, dtype=torch.bool), torch.zeros_like(t, dtype=torch.bool)
    traj = loop.run(Schedule(t, square_wave(t, 0.35, 0.0, 10.0), torch.zeros_like(t), lin, ad), stop=stop)
    n = len(traj.signals["t"])
    assert len(calls) == 2 and 0 < n < len(t) and n % 2 == 0
    # the trajectory itself says it was cut short (it used to say ok and leave that to the app)
    assert traj.status == ["interrupted"] and traj.signals["y"].shape == (1, n)
    np.testing.assert_array_equal(traj.signals["t"], t[:n].numpy())


# --- nnaug.run.pipeline.run through the compose API --------------------------------------------------------------


def test_diverged_run_keeps_its_trajectory_and_reports(compose_cfg, tmp_path):
    cfg = compose_cfg(["experiment=fig6", "sim.t_final=1.0", *ABSURD])
    result = run_app(cfg, tmp_path)
    assert result["status"] == "diverged" and 0 < result["t_diverged"] < 0.1
    traj, metrics = load_run(tmp_path)
    assert metrics["status"] == "diverged" and metrics["t_diverged"] == result["t_diverged"]
    assert traj["t"][-1] < result["t_diverged"] and len(traj["t"]) == round(result["t_diverged"] / 1e-3)
    assert all(np.isfinite(v).all() for v in traj.values())  # only the samples before the divergence
    assert not (tmp_path / "baseline.npz").exists() and "baseline" not in metrics
    assert (tmp_path / "checks.json").exists()
    assert [e.step for e in tb_scalars(tmp_path)] == list(range(0, len(traj["t"]), 10))  # TensorBoard flushed


def test_interrupted_run_keeps_its_trajectory(compose_cfg, tmp_path):
    cfg = compose_cfg(["experiment=fig6", "sim.t_final=5.0"])
    result = run_app(cfg, tmp_path, stopped=True)
    traj, metrics = load_run(tmp_path)
    assert result["status"] == metrics["status"] == "interrupted"
    assert 0 < len(traj["t"]) < 5000 and metrics["t_end"] == traj["t"][-1]
    assert not (tmp_path / "baseline.npz").exists()


def test_exact_sampling_is_stable_for_the_absurd_gain(compose_cfg, tmp_path):
    """With the default exact sampling of (31), a = exp(-gamma sigma dt) -> 0: gamma = 1e12 is a
    legal value and a bounded result, not a divergence (see ABSURD for the Euler case)."""
    cfg = compose_cfg(["experiment=fig6", "sim.t_final=1.0", "update_law.gamma=1e12", "baseline=false"])
    result = run_app(cfg, tmp_path)
    assert result["status"] == "ok" and math.isfinite(result["w_norm_final"])


# --- the command as a subprocess ------------------------------------------------------------------


def start(run_dir: Path, *overrides: str) -> Forked:
    return Forked("nnaug", *overrides, f"hydra.run.dir={run_dir}", cwd=run_dir.parent)


@pytest.fixture(scope="module")
def cli(tmp_path_factory):
    """Subprocess runs, started together: name -> (run dir, exit status, stdout, stderr)."""
    root = tmp_path_factory.mktemp("failures")
    runs = {
        "absurd": ["experiment=fig7", "sim.t_final=15", *ABSURD],
        "bad_value": ["experiment=fig7", "features.delay=0.1005"],
        "bad_design": ["experiment=fig7", "spr.T=[1,-1]"],
        "unknown_key": ["experiment=fig7", "sim.foo=1"],
        "unknown_experiment": ["experiment=nope"],
    }
    procs = {name: (root / name, start(root / name, *ov)) for name, ov in runs.items()}
    sweep = root / "sweep"
    procs["sweep"] = (sweep, Forked("nnaug", "-m", "experiment=fig6", "sim.t_final=0.5", "baseline=false",
                                    "update_law.integrator=euler", "update_law.gamma=1e12,100,-1",
                                    f"hydra.sweep.dir={sweep}", cwd=root))
    return finish(procs)


def test_absurd_gain_runs_diverges_and_is_reported(cli):
    """`nnaug experiment=fig7 update_law.gamma=1e12` with Euler sampling: the adaptive element switches on
    at 14 s and the loop diverges within a few samples."""
    run_dir, rc, stdout, stderr = cli["absurd"]
    assert rc == 3, stderr[-2000:]
    traj, metrics = load_run(run_dir)
    assert metrics["status"] == "diverged" and 14.0 < metrics["t_diverged"] < 14.1
    assert "status=diverged at t=14.0" in stdout and "Traceback" not in stderr
    np.testing.assert_allclose(traj["t"], np.arange(len(traj["t"])) * 1e-3, atol=1e-12)
    assert traj["t"][-1] < metrics["t_diverged"] and np.isfinite(traj["y"]).all()
    assert len(tb_scalars(run_dir)) == -(-len(traj["t"]) // 10)


def test_bad_value_is_refused_in_one_line(cli):
    run_dir, rc, _, stderr = cli["bad_value"]
    assert rc == 2
    assert stderr == ("nnaug: invalid: features.delay=0.1005: must be a positive multiple of sim.dt=0.001 "
                      f"-> {run_dir}\n")
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["status"] == "invalid" and metrics["reason"] in stderr
    assert not (run_dir / "trajectory.npz").exists() and not (run_dir / "tb").exists()


def test_unknown_key_or_experiment_gets_hydras_error(cli):
    _, rc, _, stderr = cli["unknown_key"]
    assert rc == 1 and "Could not override 'sim.foo'" in stderr and "Traceback" not in stderr
    _, rc, _, stderr = cli["unknown_experiment"]
    assert rc == 1 and "Could not find 'experiment/nope'" in stderr and "Traceback" not in stderr


def test_failed_design_check_stops_the_run_before_it_starts(cli):
    run_dir, rc, _, stderr = cli["bad_design"]
    assert rc == 2 and stderr.count("\n") == 1 and "Traceback" not in stderr
    assert stderr.startswith("nnaug: failed_checks: design check failed: T(s) Hurwitz (20): roots of T: 1")
    assert json.loads((run_dir / "checks.json").read_text())["passed"] is False
    assert json.loads((run_dir / "metrics.json").read_text())["status"] == "failed_checks"
    assert not (run_dir / "trajectory.npz").exists() and not (run_dir / "tb").exists()


def test_failed_design_check_runs_anyway_when_not_strict(compose_cfg, tmp_path, caplog):
    cfg = compose_cfg(["experiment=fig7", "spr.T=[1,-1]", "checks.strict=false", "sim.t_final=0.5"])
    assert run_app(cfg, tmp_path)["status"] == "ok"
    assert "design check FAIL: T(s) Hurwitz (20)" in caplog.text
    assert json.loads((tmp_path / "checks.json").read_text())["passed"] is False


def test_sweep_goes_on_past_failed_runs(cli):
    """A diverged and a refused job do not stop a sweep; each is marked in its metrics.json, and the
    command exits with the worst status."""
    sweep, rc, _, stderr = cli["sweep"]
    assert rc == 3, stderr[-2000:]
    statuses = [json.loads((sweep / str(i) / "metrics.json").read_text())["status"] for i in range(3)]
    assert statuses == ["diverged", "ok", "invalid"]
    with open(sweep / "summary.csv", newline="") as f:
        assert [row["status"] for row in csv.DictReader(f)] == statuses
    assert "nnaug: invalid: update_law.gamma=-1: must be a finite number >= 0" in stderr
    assert "Traceback" not in stderr


#: simulated seconds of the runs that are signalled: 600 000 samples on eager torch (tens of microseconds each),
#: seconds of loop on any CPU, while the signal comes before the loop starts (the run stops after its first chunk)
LONG_RUN_S = 600


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """Two long runs, each signalled (SIGINT, SIGTERM) once it is under way and its loop not yet started: its
    metrics.json says running and it logged the design-check table, which comes just before the loop is
    built. The real console script, in a subprocess. Name -> (run dir, exit status, stdout, stderr)."""
    root = tmp_path_factory.mktemp("killed")
    args = ["experiment=fig7", f"sim.t_final={LONG_RUN_S}", "sim.engine=eager", "sinks.tensorboard.weights_every=0"]
    procs = {sig: (root / sig.name, subprocess.Popen([*console_script(), *args, f"hydra.run.dir={root / sig.name}"],
                                                     cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                                     text=True))
             for sig in (signal.SIGINT, signal.SIGTERM)}
    out = {}
    for sig, (run_dir, p) in procs.items():
        for line in p.stdout:  # the checks are logged after the signal handlers are set, before the loop is built
            if "design checks of fig7" in line:
                break
        else:
            pytest.fail(f"{sig.name}: the run ended before its design checks: {p.communicate()[1][-2000:]}")
        assert json.loads((run_dir / "metrics.json").read_text())["status"] == "running"
        assert p.poll() is None
        p.send_signal(sig)
    for sig, (run_dir, p) in procs.items():
        stdout, stderr = p.communicate(timeout=DEADLINE)
        out[sig.name] = (run_dir, p.returncode, stdout, stderr)
    return out


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_run_killed_part_way_writes_complete_results(killed, name):
    """A long run signalled part-way stops cleanly: a complete, loadable trajectory.npz of the samples
    so far, metrics.json with status interrupted, TensorBoard closed, exit status 130."""
    run_dir, rc, stdout, stderr = killed[name]
    assert rc == 130, stderr[-2000:]
    assert "Traceback" not in stderr and "status=interrupted" in stdout and f"{name}: stopping" in stdout
    traj, metrics = load_run(run_dir)
    n = len(traj["t"])
    assert metrics["status"] == "interrupted" and 0 < n < round(LONG_RUN_S / 1e-3)
    assert all(v.shape == (n,) for v in traj.values())
    assert metrics["t_end"] == pytest.approx(traj["t"][-1])
    assert len(tb_scalars(run_dir)) == -(-n // 10)
    assert not (run_dir / "baseline.npz").exists()
    assert not list(run_dir.glob(".*.tmp")) and not list(run_dir.rglob(".tmp-*"))  # no temporary file left


# --- atomic results -------------------------------------------------------------------------------


def test_a_failed_write_leaves_the_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "trajectory.npz"
    save_npz(path, {"t": np.arange(3.0), "y": np.ones(3)})
    before = path.read_bytes()

    def broken(f, **arrays):
        f.write(b"PK\x03\x04 half an archive")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", broken)
    with pytest.raises(KeyboardInterrupt):
        save_npz(path, {"t": np.arange(5.0), "y": np.zeros(5)})
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["trajectory.npz"]
    save_json(tmp_path / "metrics.json", {"status": "ok"})
    with pytest.raises(TypeError):
        save_json(tmp_path / "metrics.json", {"status": object()})
    assert json.loads((tmp_path / "metrics.json").read_text()) == {"status": "ok"}
    assert len(list(tmp_path.iterdir())) == 2


def test_every_result_is_written_through_a_rename(compose_cfg, tmp_path, monkeypatch):
    """trajectory.npz, metrics.json and checks.json each appear by os.replace of a complete file."""
    replaced = []
    real = os.replace

    def spy(src, dst):
        replaced.append(Path(dst).name)
        return real(src, dst)

    monkeypatch.setattr(nnaug.atomic.os, "replace", spy)
    run_app(compose_cfg(["experiment=fig6", "sim.t_final=0.2"]), tmp_path)
    assert {"checks.json", "trajectory.npz", "baseline.npz", "metrics.json"} <= set(replaced)
