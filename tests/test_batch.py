"""Batched runs: per-member values from the config, and a batch equal to its members run one by one."""

import json
import os

import numpy as np
import pytest
import torch

from nnaug.run import batch, pipeline
from nnaug.run.config import resolve
from nnaug.run.pipeline import ALL_CORES_FROM, prepare, simulate, simulator, torch_threads
from nnaug.run.status import RunRecord

from helpers import hydra_compose


def _cfg(*overrides):
    with hydra_compose(["experiment=fig7", "sim.t_final=2.0", "scenario.linear_on=0.0",
                        "scenario.adaptive_windows=[[0.5,100]]", *overrides]) as cfg:
        return cfg


def expand(cfg):
    """The number of members and each per-member key's values, of the composed ``cfg``."""
    return batch.expand(resolve(cfg))


@pytest.mark.parametrize("spec, values", [
    ([1, 2, 3], [1, 2, 3]),
    ("range(0, 4)", [0, 1, 2, 3]),
    ("range(0.5, 2, 0.5)", [0.5, 1.0, 1.5]),
    ("linspace(1, 2, 3)", [1.0, 1.5, 2.0]),
    ("logspace(0, 2, 3)", [1.0, 10.0, 100.0]),
])
def test_parse_values(spec, values):
    np.testing.assert_allclose(batch.parse_values("k", spec), values, rtol=1e-12)


@pytest.mark.parametrize("spec", ["range(0)", "arange(0, 3)", "linspace(0, 1, 2.5)", "linspace(0, 1)", []])
def test_parse_values_refuses_bad_specs(spec):
    with pytest.raises(ValueError, match="batch.values.k"):
        batch.parse_values("k", spec)


def test_grid_and_zip():
    cfg = _cfg("+batch.values={update_law.gamma: [50, 100, 200], seed: [0, 1]}")
    n, cols = expand(cfg)
    assert n == 6
    assert list(zip(cols["update_law.gamma"], cols["seed"])) == [(50, 0), (50, 1), (100, 0), (100, 1), (200, 0),
                                                                  (200, 1)]
    n, cols = expand(_cfg("batch.mode=zip", "+batch.values={update_law.gamma: [50, 100], seed: [3, 4]}"))
    assert n == 2 and cols == {"update_law.gamma": [50, 100], "seed": [3, 4]}
    with pytest.raises(ValueError, match="different lengths"):
        expand(_cfg("batch.mode=zip", "+batch.values={update_law.gamma: [50, 100], seed: [3]}"))
    with pytest.raises(ValueError, match="batch.values.controller.K1: not a per-member key"):
        expand(_cfg("+batch.values={controller.K1: [1, 2]}"))


def test_batch_of_8_gains_equals_the_8_runs():
    """Eight members with different Gamma, sigma, friction, width and disturbance gain == 8 runs."""
    gammas, sigmas = [25.0 * (i + 1) for i in range(8)], [0.1 * (i + 1) for i in range(8)]
    coulomb, gain = [0.001 * i for i in range(8)], [0.5 + 0.25 * i for i in range(8)]
    values = {"update_law.gamma": gammas, "update_law.sigma": sigmas, "plant.coulomb": coulomb,
              "plant.stiction": [c + 0.002 for c in coulomb], "approximator.width": [2.0 + 0.1 * i for i in range(8)],
              "scenario.disturbance_gain": gain}
    cfg = _cfg("batch.mode=zip", "+batch.values=" + json.dumps(values).replace('"', ""))
    p = prepare(cfg)
    assert p.blocks.n_members == 8 and len(set(map(id, p.blocks.plants))) == 8  # an ensemble of plants
    traj, _ = simulate(p, simulator(p), adaptive=True)
    assert traj.status == ["ok"] * 8
    for b in range(8):
        # ++: scenario.disturbance_gain is a constructor default, no key of the YAML file
        one = prepare(_cfg(*(f"++{k}={v[b]}" for k, v in p.columns.items())))
        single, _ = simulate(one, simulator(one), adaptive=True)
        for key in ("y", "u", "w_norm", "y_m"):
            np.testing.assert_allclose(traj.signals[key][b], single.signals[key][0], rtol=1e-9, atol=1e-12,
                                       err_msg=f"{key}[{b}]")
    assert len({round(float(traj.signals["w_norm"][b, -1]), 9) for b in range(8)}) == 8


def test_batched_run_writes_per_member_metrics_and_the_best(tmp_path):
    cfg = _cfg("sim.record_every=10", "+batch.values={update_law.gamma: [1e12, 50, 100]}",
               "update_law.integrator=euler", "scenario.phases={last_8s: [1.0, 2.0]}")
    with RunRecord(tmp_path, cfg.name) as record:
        result = pipeline.run(cfg, record)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["n_members"] == 3 and [m["status"] for m in saved["members"]] == ["diverged", "ok", "ok"]
    assert saved["status"] == "partly_diverged"  # the others ran on to the end
    assert saved["n_diverged"] == 1 and saved["members"][0]["t_diverged"] is not None
    best = saved["best"]
    rank = {b: saved["members"][b]["phases"]["last_8s"]["rms_y_ynom"] for b in (1, 2)}
    assert [b["member"] for b in best] == sorted(rank, key=rank.get)
    assert result["member_shown"] == best[0]["member"]
    arrays = np.load(tmp_path / "trajectory.npz")
    assert arrays["y"].shape == (3, 200) and arrays["t"].shape == (200,)
    assert np.all(np.isfinite(arrays["y"][1:]))


TORCH, NATIVE = ALL_CORES_FROM["torch"], ALL_CORES_FROM["native"]


@pytest.mark.parametrize("threads, members, native, expected", [
    (None, 1, False, 1), (None, TORCH - 1, False, 1), (None, TORCH, False, os.cpu_count()),
    (None, NATIVE - 1, True, 1), (None, NATIVE, True, os.cpu_count()), (3, 4096, True, 3), (0, 1, False, 0)])
def test_torch_threads_by_batch_size(threads, members, native, expected):
    """sim.threads null: one thread for small batches, every core for large ones (from fewer members on the native
    kernel); a number is used as given."""
    c = resolve(_cfg("sim.threads=null" if threads is None else f"sim.threads={threads}"))
    before = torch.get_num_threads()
    with torch_threads(c, members, native):
        inside = torch.get_num_threads()
    assert inside == (expected or before)  # 0: torch's own setting
    assert torch.get_num_threads() == before  # restored
