"""Hydra configs through the compose API: every config group option instantiates, the public keys
exist and can be overridden, and each experiment is the scenario of design.md section 4."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra.utils import instantiate

from nnaug.approximators import GaussianRBF
from nnaug.rules import ConfigError
from nnaug.run.config import config_dir
from nnaug.run.pipeline import prepare, simulate, simulator
from nnaug.sim.driver import Simulator

CONFIG_DIR = Path(config_dir())
OPTIONS = sorted((p.parent.name, p.stem) for p in CONFIG_DIR.glob("*/*.yaml"))
GROUPS = sorted({g for g, _ in OPTIONS} - {"experiment"})


def test_config_dir_has_every_group():
    assert (CONFIG_DIR / "config.yaml").is_file()
    assert {"plant", "model", "controller", "compensator", "spr", "features", "approximator", "update_law",
            "experiment"} <= {g for g, _ in OPTIONS}


def instantiate_group(cfg, group):
    if group == "approximator":
        return instantiate(cfg.approximator, n_eta=instantiate(cfg.features).n_eta(cfg.sim.dt))
    return instantiate(cfg[group])


def build_loop(cfg):
    """The simulator of the composed configuration, validated and built as a run does."""
    return simulator(prepare(cfg))


@pytest.mark.parametrize("group, option", [o for o in OPTIONS if o[0] != "experiment"])
def test_every_group_option_instantiates(compose_cfg, group, option):
    cfg = compose_cfg([f"{group}={option}"])
    obj = instantiate_group(cfg, group)
    assert obj is not None
    assert isinstance(build_loop(cfg), Simulator)


@pytest.mark.parametrize("experiment", [o for g, o in OPTIONS if g == "experiment"])
def test_every_experiment_builds_and_runs_briefly(compose_cfg, experiment):
    cfg = compose_cfg([f"experiment={experiment}", "sim.t_final=0.2"])
    assert cfg.name == experiment
    p = prepare(cfg)
    traj, _ = simulate(p, simulator(p), adaptive=cfg.adaptive.enabled)
    n = p.blocks.n_members  # an ensemble experiment is a batch
    assert traj.status == ["ok"] * n and traj.signals["y"].shape == (n, math.ceil(200 / cfg.sim.record_every))


PUBLIC = [
    ("seed", 11), ("sim.dt", 0.002), ("sim.t_final", 3.5), ("adaptive.enabled", False), ("plant.J", 0.02),
    ("plant.K", 2.0), ("plant.B", 0.003), ("plant.K_vt", 0.5), ("plant.K_d", 0.07), ("plant.coulomb", 0.001),
    ("plant.stiction", 0.0095), ("approximator.n_centers", 40), ("update_law.gamma", 50.0), ("update_law.sigma", 0.2),
]


def test_public_keys_exist(compose_cfg):
    cfg = compose_cfg()
    for key, _ in PUBLIC:
        node = cfg
        for part in key.split("."):
            assert part in node, key
            node = node[part]
    assert cfg.name == "fig7"  # the default experiment


@pytest.mark.parametrize("key, value", PUBLIC)
def test_public_key_override_takes_effect(compose_cfg, key, value):
    cfg = compose_cfg([f"{key}={value}"])
    node = cfg
    for part in key.split("."):
        node = node[part]
    assert node == value
    group, _, name = key.partition(".")
    if group == "plant":
        plant = instantiate(cfg.plant)
        got = plant.J if name == "J" else getattr(plant, name)
        assert got == ([value] * 3 if name == "J" else value)
        A = plant.continuous().A
        assert A[3, 0] == pytest.approx(-plant.K / plant.J[0])
    elif group == "approximator":
        assert instantiate_group(cfg, group).n_basis == value
    elif group == "update_law":
        assert getattr(instantiate(cfg.update_law), name).item() == value
    elif key == "seed":
        rbf = instantiate_group(cfg, "approximator")
        assert torch.equal(rbf.centers, GaussianRBF(rbf.centers.shape[1], seed=value).centers)
    elif key == "sim.dt":
        scenario = instantiate(cfg.scenario)
        t = scenario.grid(cfg.sim.dt, cfg.sim.t_final)
        assert len(t) == round(cfg.sim.t_final / value) and float(t[1] - t[0]) == value
        # (build_loop below: the feature delay 0.1 s is still a multiple of dt)
    assert isinstance(build_loop(cfg), Simulator)


def test_list_overrides(compose_cfg):
    """A list value of a key that takes one (plant.J: one per disk), and per-member gains: a block describes one
    member, so a list of gains is refused, and the same gains as batch.values stack one law per member."""
    cfg = compose_cfg(["plant.J=[0.01,0.02,0.03]"])
    assert instantiate(cfg.plant).J == [0.01, 0.02, 0.03]
    with pytest.raises(ConfigError, match=r"^update_law.gamma=\[50.0, 100.0\]: must be a finite number >= 0"):
        prepare(compose_cfg(["update_law.gamma=[50.0,100.0]", "update_law.sigma=[0.5,0.25]"]))
    p = prepare(compose_cfg(["batch.mode=zip", "+batch.values={update_law.gamma: [50.0, 100.0], "
                             "update_law.sigma: [0.5, 0.25]}"]))
    law = p.blocks.update_law
    assert law.gamma.shape == (2, 1) and law.gamma.flatten().tolist() == [50.0, 100.0]
    assert law.sigma.flatten().tolist() == [0.5, 0.25]


def test_fig7_scenario_is_design_section_4(compose_cfg):
    cfg = compose_cfg(["experiment=fig7"])
    assert cfg.sim.t_final == 45.0
    assert (cfg.controller.K1, cfg.controller.a1) == (1.853, 8.0)
    sc = instantiate(cfg.scenario)
    t = sc.grid(cfg.sim.dt, cfg.sim.t_final)
    s = sc.signals(t)
    tn = t.numpy()
    twenty = math.radians(20)
    y_c = np.where(tn < 22, 0.0, np.where(np.mod(tn - 22, 5.0) < 2.5, twenty, -twenty))
    np.testing.assert_allclose(s["y_c"].numpy(), y_c, rtol=1e-7, atol=0)
    V_d = np.where(tn < 22, 0.7 * np.sin(15.7 * tn),
                   0.4 * (np.sin(tn) + np.sin(3 * tn) + np.sin(15.7 * tn) + np.sin(27.7 * tn)))
    np.testing.assert_allclose(s["V_d"].numpy(), V_d, atol=1e-12)
    np.testing.assert_array_equal(s["linear_on"].numpy(), tn >= 7)
    np.testing.assert_array_equal(s["adaptive_on"].numpy(), ((tn >= 14) & (tn < 22)) | (tn >= 29))


def test_fig6_scenario_is_design_section_4(compose_cfg):
    cfg = compose_cfg(["experiment=fig6"])
    assert cfg.sim.t_final == 30.0
    assert (cfg.controller.K1, cfg.controller.a1) == (0.67, 4.8)
    assert cfg.plant.stiction > 0
    sc = instantiate(cfg.scenario)
    t = sc.grid(cfg.sim.dt, cfg.sim.t_final)
    s = sc.signals(t)
    tn = t.numpy()
    np.testing.assert_allclose(s["y_c"].numpy(), np.where(np.mod(tn, 10) < 5, math.radians(20), 0.0), rtol=1e-7)
    np.testing.assert_array_equal(s["V_d"].numpy(), 0.0)
    assert s["linear_on"].all() and s["adaptive_on"].all()


@pytest.mark.parametrize("overrides, check", [
    (["approximator=shl", "approximator.n_hidden=7", "approximator.activation=tanh"],
     lambda a, law: a.n_basis == 8 and a.tanh and a.V0.shape == (1, 12, 7)),
    (["approximator=shl", "approximator.init_scale=0.2", "seed=4"],
     lambda a, law: float(a.V0.abs().max()) <= 0.2 and torch.equal(a.V0, type(a)(12, init_scale=0.2, seed=4).V0)),
    (["approximator.placement=grid", "approximator.grid_levels=3"],
     lambda a, law: len({tuple(c) for c in a.centers.tolist()}) == 78 and set(a.centers[:, 1:].flatten().tolist())
     == {-1.0, 0.0, 1.0}),
    (["update_law=e_mod", "update_law.sigma=3.0", "update_law.gamma_v=7.0"],
     lambda a, law: law.sigma.item() == 3.0 and law.gamma_v.item() == 7.0 and law.gamma.item() == 100.0),
    (["update_law=projection", "update_law.w_max=0.3", "update_law.v_max=2.0", "update_law.epsilon=0.5"],
     lambda a, law: law.bounds == [0.3, 2.0] and law.epsilon == 0.5),
    (["update_law=projection"], lambda a, law: law.bounds == [1.0, 1.0] and law.gamma_v.item() == 100.0),
    (["update_law=sigma_mod", "update_law.integrator=euler"], lambda a, law: law.integrator == "euler"),
])
def test_approximator_and_update_law_keys_take_effect(compose_cfg, overrides, check):
    cfg = compose_cfg(overrides)
    loop = build_loop(cfg)
    assert check(loop.approximator, loop.stepper.update_law)
