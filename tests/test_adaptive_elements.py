"""Each update law with each approximator through the loop (issue 3): a short fig7-like run for the six
combinations, its nu_ad and ||W|| rebuilt from the recorded signals with the equations written out
(tests/helpers.py), and the projection's bound on the recorded ||W||."""

import logging
import math

import numpy as np
import pytest
import torch

from nnaug.approximators import GaussianRBF, SingleHiddenLayer
from nnaug.features import DelayedIO
from nnaug.linear import lead_controller
from nnaug.update_laws import EModification, Projection, SigmaModification

from helpers import (
    DT,
    LEAD_FIG7,
    eta_from_signals,
    grid,
    make_loop,
    naive_e_mod,
    naive_projection,
    naive_rbf,
    naive_sigma_mod,
    naive_single_hidden_layer,
    rebuild_adaptive_path,
    run,
    square_wave,
)

T_FINAL, T_ON = 2.5, 0.3
SNAPSHOT_EVERY = 70  # samples; not a divisor of the loop's chunks

#: the configs' defaults (configs/update_law/*.yaml)
LAWS = {
    "sigma_mod": (lambda: SigmaModification(gamma=100.0, sigma=0.5), lambda: naive_sigma_mod(100.0, 0.5)),
    "e_mod": (lambda: EModification(gamma=100.0, sigma=20.0), lambda: naive_e_mod(100.0, 20.0)),
    "projection": (lambda: Projection(gamma=100.0, w_max=1.0), lambda: naive_projection(100.0, 1.0)),
}


def approximator(name, n_eta):
    return GaussianRBF(n_eta, seed=2) if name == "rbf" else SingleHiddenLayer(n_eta, seed=2)


def naive_forward(approx):
    if isinstance(approx, GaussianRBF):
        return naive_rbf(approx.centers.numpy(), 5**0.5)
    return naive_single_hidden_layer("sigmoid", 1.0, 1.0)


def fig7_like(approx, law, dtype=torch.float64, weights_every=0):
    """2.5 s of fig7's tracking phase, compressed: lead (omega_n = 5), a +-20 deg square wave of period 2 s,
    the four-tone disturbance, friction; the adaptive element on from 0.3 s. Returns (signals, traj, on)."""
    features = DelayedIO()
    loop = make_loop(features=features, approximator=approx, update_law=law,
                     controller=lead_controller(**LEAD_FIG7)).to(dtype)
    t = grid(T_FINAL)
    V_d = 0.4 * (torch.sin(t) + torch.sin(3 * t) + torch.sin(15.7 * t) + torch.sin(27.7 * t))
    y_c = square_wave(t, math.radians(20), math.radians(-20), 2.0)
    sig, traj = run(loop, t, y_c, V_d, adaptive=lambda t: t >= T_ON, weights_every=weights_every)
    return sig, traj, t.numpy() >= T_ON


@pytest.mark.parametrize("law_name", list(LAWS))
@pytest.mark.parametrize("approx_name", ["rbf", "shl"])
def test_law_with_approximator_through_the_loop(approx_name, law_name, caplog):
    """Finite signals, the element active, the stepper compiled, and nu_ad, ||W|| and the snapshots
    of every parameter equal to the equations rebuilt from the recorded signals (exact up to rounding)."""
    features = DelayedIO()
    approx = approximator(approx_name, features.n_eta(DT))
    make_law, make_naive = LAWS[law_name]
    with caplog.at_level(logging.WARNING, logger="nnaug.sim.engines"):
        sig, traj, on = fig7_like(approx, make_law(), weights_every=SNAPSHOT_EVERY)
    assert not [r for r in caplog.records if "uncompiled" in r.getMessage()]  # the TorchScript path ran
    assert traj.status == ["ok"]
    for name in ("y", "u", "y_m", "y_ad", "nu_ad", "nu_dc", "w_norm"):
        assert np.isfinite(sig[name]).all(), name
    assert sig["w_norm"][on].max() > 0.05 and np.abs(sig["nu_ad"]).max() > 0.05  # it adapted
    params0 = [p[0].numpy() for p in approx.init_params(1, torch.float64, "cpu")]
    nu, w_norm, thetas = rebuild_adaptive_path(sig, eta_from_signals(sig, features), on, naive_forward(approx),
                                               make_naive(), params0)
    np.testing.assert_allclose(sig["nu_ad"], nu, rtol=0, atol=1e-10)
    np.testing.assert_allclose(sig["w_norm"], w_norm, rtol=1e-10, atol=1e-13)
    assert list(traj.weights) == list(approx.param_names)
    np.testing.assert_allclose(traj.weight_times, sig["t"][::SNAPSHOT_EVERY], rtol=0, atol=0)
    for snapshots, theta in zip(traj.weights.values(), thetas):
        np.testing.assert_allclose(snapshots[:, 0], theta[::SNAPSHOT_EVERY], rtol=1e-10, atol=1e-13)
    if law_name == "projection":
        assert sig["w_norm"].max() <= 1.0


def test_late_switch_ons_see_the_whole_feature_window():
    """Two windows of the element, each switching on more than the features' reach (0.5 s) after the
    last one or the start, which is when the loop starts filling the delay line: nu_ad and ||W|| still
    equal the equations with every lagged sample in eta."""
    features = DelayedIO()
    assert (features.n_y - 1) * features.delay == pytest.approx(0.5)  # the oldest y in eta
    approx = GaussianRBF(features.n_eta(DT), seed=2)
    loop = make_loop(features=features, approximator=approx, update_law=SigmaModification(gamma=100.0, sigma=0.5),
                     controller=lead_controller(**LEAD_FIG7))
    t = grid(T_FINAL)
    V_d = 0.4 * (torch.sin(t) + torch.sin(15.7 * t))

    def windows(t):
        return ((t >= 0.8) & (t < 1.4)) | (t >= 2.1)

    sig, traj = run(loop, t, square_wave(t, math.radians(20), math.radians(-20), 2.0), V_d, adaptive=windows)
    on = windows(t).numpy()
    assert traj.status == ["ok"] and np.abs(sig["nu_ad"][t.numpy() >= 2.1]).max() > 0.01
    params0 = [p[0].numpy() for p in approx.init_params(1, torch.float64, "cpu")]
    nu, w_norm, _ = rebuild_adaptive_path(sig, eta_from_signals(sig, features), on, naive_forward(approx),
                                          naive_sigma_mod(100.0, 0.5), params0)
    np.testing.assert_allclose(sig["nu_ad"], nu, rtol=0, atol=1e-10)
    np.testing.assert_allclose(sig["w_norm"], w_norm, rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("approx_name", ["rbf", "shl"])
def test_tight_projection_bound_binds_and_holds(approx_name):
    """w_max = 0.05, which the default gains reach within 0.3 s: the recorded ||W|| enters the band
    [w_max / sqrt(1 + eps), w_max] and never exceeds w_max; the run still matches the equations."""
    w_max = 0.05
    features = DelayedIO()
    approx = approximator(approx_name, features.n_eta(DT))
    sig, traj, on = fig7_like(approx, Projection(gamma=100.0, w_max=w_max))
    assert traj.status == ["ok"] and np.isfinite(sig["y"]).all()
    w = sig["w_norm"]
    assert w.max() > w_max / math.sqrt(1.1)  # the projection acts...
    assert (w > 0.99 * w_max).mean() > 0.3  # ...most of the time
    params0 = [p[0].numpy() for p in approx.init_params(1, torch.float64, "cpu")]
    nu, w_ref, _ = rebuild_adaptive_path(sig, eta_from_signals(sig, features), on, naive_forward(approx),
                                         naive_projection(100.0, w_max), params0)
    np.testing.assert_allclose(sig["nu_ad"], nu, rtol=0, atol=1e-10)
    np.testing.assert_allclose(w, w_ref, rtol=1e-10, atol=1e-13)
    assert w.max() <= w_max, f"max ||W|| - w_max = {w.max() - w_max:.3g}"


def test_tight_projection_bound_in_float32():
    w_max = 0.05
    sig, traj, _ = fig7_like(GaussianRBF(DelayedIO().n_eta(DT), seed=2), Projection(gamma=100.0, w_max=w_max),
                             dtype=torch.float32)
    assert traj.status == ["ok"] and sig["w_norm"].dtype == np.float32
    assert sig["w_norm"].max() > w_max / math.sqrt(1.1)
    assert sig["w_norm"].max() <= np.float32(w_max), f"max ||W|| = {sig['w_norm'].max()!r}"
