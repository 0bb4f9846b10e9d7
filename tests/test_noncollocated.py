"""The non-collocated case (Fig. 12): the middle-disk model against its hand derivation, the LQG
controller against python-control's lqr/lqe, and the fig12 experiment (a short run; the full run,
slow, holds the augmented controller to the improvement over LQG alone measured when it was tuned)."""

import math

import control as ct
import numpy as np
import pytest
from hydra.utils import instantiate

from nnaug import metrics as M
from nnaug.linear import lqg_controller, middle_disk_model, nominal_loop, plant_model, relative_degree
from nnaug.plant import TorsionalPendulum
from nnaug.run.pipeline import prepare, simulate, simulator

from helpers import B_DAMP, C_MODEL, K_N, K_SHAFT, K_VT, J, rounding

S = 1j * np.array([0.01, 0.3, 1.0, 5.0, 16.0, 19.6, 27.7, 100.0])
WEIGHTS = {"q_y": 30.0, "q_dy": 30.0, "rho": 1.0, "w": 1.0, "v": 1.0}


def freq(sys, out=0, s=S):
    A, B, C, D = sys.A, sys.B[:, :1], sys.C[out:out + 1], sys.D[out, 0]
    return np.array([(C @ np.linalg.solve(x * np.eye(len(A)) - A, B)).item() + D for x in s])


def test_middle_disk_model_is_the_rigid_top_shaft_chain():
    m = middle_disk_model(J=J, K=K_SHAFT, B=B_DAMP, K_vt=K_VT)
    # disks 1 and 2 one body (2J, 2B) on the shaft K to disk 3 (J, B), from (53) in theta_2, theta_3
    top, bottom = 2 * J * S**2 + 2 * B_DAMP * S + K_SHAFT, J * S**2 + B_DAMP * S + K_SHAFT
    G = K_VT * K_SHAFT / (top * bottom - K_SHAFT**2)
    np.testing.assert_allclose(freq(m, 0), G, rtol=1e-10)
    np.testing.assert_allclose(freq(m, 1), G, rtol=1e-10)  # x_m[0] = theta_2
    np.testing.assert_allclose(freq(m, 2), S * G, rtol=1e-10)  # x_m[1] = its rate
    theta_3 = top * G / K_SHAFT  # the top body's equation: (2J s^2 + 2B s + K) theta_2 = K theta_3
    np.testing.assert_allclose(freq(m, 3), theta_3 - G, rtol=1e-10)  # x_m[2]: the twist theta_3 - theta_2
    np.testing.assert_allclose(freq(m, 4), S * (theta_3 - G), rtol=1e-10)  # x_m[3]: its rate
    assert m.output_labels == ["y_m", "x_m[0]", "x_m[1]", "x_m[2]", "x_m[3]"] and m.input_labels == ["u_m"]


def test_middle_disk_model_relative_degree_rest_and_low_frequency():
    m = middle_disk_model()
    r, D_r = relative_degree(m)
    assert r == 4 and D_r == pytest.approx(K_SHAFT * K_VT / (2 * J**2), rel=1e-12)
    # every [y, 0, 0, 0] is a rest state with output y
    np.testing.assert_allclose(m.A @ [1.0, 0, 0, 0], 0.0, atol=rounding(m.A))
    assert (m.C[0] @ [1.0, 0, 0, 0]) == 1.0
    # its low-frequency part is the collocated model (55): K_n = K_vt/(3J), c = B/J
    s = 1j * np.array([1e-3, 1e-2])
    np.testing.assert_allclose(freq(m, 0, s), freq(plant_model(K_n=K_N, c=C_MODEL), 0, s), rtol=2e-3)
    # the true plant with J3 = 1.5 J: same relative degree, a different high-frequency gain (unknown to the model)
    r_p, D_p = relative_degree(TorsionalPendulum(J=[J, J, 1.5 * J], output_disk=2).continuous())
    assert r_p == 4 and D_p == pytest.approx(K_SHAFT * K_VT / (J * 1.5 * J), rel=1e-12)


@pytest.mark.parametrize("model", [middle_disk_model(), plant_model()])
def test_lqg_gains_are_those_of_lqr_and_lqe(model):
    ctrl = lqg_controller(model, **WEIGHTS)
    A, B, C = model.A, model.B, model.C[:1]
    K, _, E_r = ct.lqr(A, B, 30.0 * C.T @ C + 30.0 * (C @ A).T @ (C @ A), 1.0)
    L, _, E_e = ct.lqe(A, B, C, 1.0, 1.0)
    np.testing.assert_allclose(ctrl.A, A - B @ K - L @ C, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ctrl.B, -L, rtol=1e-12)
    np.testing.assert_allclose(ctrl.C, -K, rtol=1e-12)
    assert np.all(ctrl.D == 0) and ctrl.input_labels == ["e"] and ctrl.output_labels == ["u_lc"]
    # the nominal loop (8) on the model: stable, its poles the regulator's and the estimator's (separation)
    F = nominal_loop(model, ctrl)
    poles = np.linalg.eigvals(F.A)
    assert poles.real.max() < 0
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(np.r_[E_r, E_e]), rtol=1e-8)
    # type 1: a constant command is tracked without steady-state error
    assert ct.dcgain(F) == pytest.approx(1.0, rel=1e-9)


def test_lqg_weights_change_the_design():
    m = middle_disk_model()
    slow, fast = (np.linalg.eigvals(nominal_loop(m, lqg_controller(m, q_y=q)).A) for q in (1.0, 1000.0))
    assert np.sort(np.abs(fast)).sum() > np.sort(np.abs(slow)).sum()


def test_fig12_configuration(compose_cfg):
    cfg = compose_cfg(["experiment=fig12"])
    assert cfg.name == "fig12" and cfg.sim.t_final == 45.0 and cfg.checks.r == 4
    plant, model, ctrl = instantiate(cfg.plant), instantiate(cfg.model), instantiate(cfg.controller)
    assert plant.output_disk == 2 and plant.J[2] > plant.J[0] == plant.J[1]
    assert relative_degree(model)[0] == 4 and len(cfg.features.scale_x_m) == model.nstates
    assert np.linalg.eigvals(nominal_loop(model, ctrl).A).real.max() < 0
    # the LQG loop is stable on the true plant too (frictionless, linear)
    true = plant.continuous()
    loop = ct.feedback(ct.series(ctrl, ct.ss(true.A, true.B[:, :1], true.C, 0)), 1)
    assert ct.poles(loop).real.max() < 0
    sc = instantiate(cfg.scenario)
    assert sc.linear_on == 7.0 and sc.adaptive_windows == [(14.0, 22.0), (29.0, 45.0)]


def fig12_run(compose_cfg, overrides=(), adaptive=True):
    cfg = compose_cfg(["experiment=fig12", *overrides])
    p = prepare(cfg)
    traj, _ = simulate(p, simulator(p), adaptive=adaptive)
    return cfg, traj


def test_fig12_short_run_is_finite(compose_cfg):
    _, traj = fig12_run(compose_cfg, ["sim.t_final=3.0", "scenario.linear_on=0.5",
                                        "scenario.adaptive_windows=[[1.0,3.0]]"])
    sig = traj.member(0).signals
    assert traj.status == ["ok"] and sig["y"].shape == (3000,)
    for name in ("y", "y_m", "u", "nu_ad", "nu_dc", "w_norm"):
        assert np.isfinite(sig[name]).all(), name
    on = sig["t"] >= 1.0
    assert np.abs(sig["nu_ad"][on]).max() > 0 and sig["w_norm"][-1] > 0  # the adaptive element acted


#: rms(y - y_nom) over the last 8 s, degrees, when fig12 was tuned: 1.76 augmented, 13.12 LQG alone,
#: 1.98 with the error compensator alone (Gamma_W = 0)
@pytest.mark.slow
def test_fig12_augmented_tracks_far_better_than_lqg_alone(compose_cfg):
    runs = {}
    for name, overrides, adaptive in (("augmented", [], True), ("lqg", [], False),
                                      ("compensator_alone", ["update_law.gamma=0"], True)):
        cfg, traj = fig12_run(compose_cfg, overrides, adaptive)
        assert traj.status == ["ok"]
        runs[name] = M.run_metrics(traj.member(0).signals, instantiate(cfg.scenario).phases, [15.7])
    last = {k: math.degrees(v["last_8s"]["rms_y_ynom"]) for k, v in runs.items()}
    assert last["lqg"] > 8.0  # LQG alone performs very poorly on the true plant
    assert last["augmented"] / last["lqg"] < 0.2
    assert last["augmented"] < 0.95 * last["compensator_alone"]  # the NN adds to the error compensator
    # adaptation keeps improving (slower than collocated): the last 8 s beat the whole tracking phase
    assert runs["augmented"]["last_8s"]["rms_y_ynom"] < 0.7 * runs["augmented"]["adaptive_tracking"]["rms_y_ynom"]
    # and disturbance rejection (command zero) is no worse than LQG alone
    assert runs["augmented"]["rejection_settled"]["rms_y_ynom"] < 1.05 * runs["lqg"]["rejection_settled"]["rms_y_ynom"]
