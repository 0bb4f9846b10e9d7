"""The lead/lag with integral action (the Fig. 6 comparison): its transfer function and the margins the
paper quotes on the model (55), and the fig6_integral experiment: the stuck disk's error is removed
in steps while the integrator winds up (the staircase), which fig6's 5 s holds are too short to show."""

import math

import control as ct
import numpy as np
import pytest
from hydra.utils import instantiate

from nnaug.linear import integral_controller, plant_model
from nnaug.run.pipeline import prepare, simulate, simulator

from helpers import C_MODEL, K_N

S = 1j * np.array([0.01, 0.5, 2.5, 10.0, 100.0])


def loop_on_model(**kw):
    return ct.series(integral_controller(**kw), plant_model(K_n=K_N, c=C_MODEL)[0, 0])


def test_integral_controller_is_lead_times_pi():
    ctrl = integral_controller(K1=2.0, a1=5.0, b1=0.3, K_i=1.2)
    G = np.array([ct.evalfr(ctrl, s) for s in S])
    np.testing.assert_allclose(G, 2.0 * (S + 0.3) / (S + 5.0) * (1 + 1.2 / S), rtol=1e-12)
    assert ctrl.input_labels == ["e"] and ctrl.output_labels == ["u_lc"]
    assert np.abs(ct.poles(ctrl)).min() < 1e-12  # the pole at zero


def test_integral_controller_meets_the_quoted_margins(compose_cfg):
    cfg = compose_cfg(["experiment=fig6_integral"])
    assert cfg.controller.K_i == 1.5
    gm, pm, _, wc = ct.margin(ct.series(instantiate(cfg.controller), instantiate(cfg.model)[0, 0]))
    assert wc == pytest.approx(2.5, abs=0.1) and pm == pytest.approx(55.6, abs=1.0)
    assert gm > 1e6  # the phase stays above -180 deg: no phase crossover
    # the paper's higher integral gain: less phase margin, a higher crossover
    _, pm25, _, wc25 = ct.margin(loop_on_model(K_i=2.5))
    assert pm25 < pm - 5 and wc25 > wc
    # integral action: a constant command is tracked on the model
    assert ct.dcgain(ct.feedback(loop_on_model(), 1)) == pytest.approx(1.0)


def test_fig6_integral_is_fig6_without_the_adaptive_element(compose_cfg):
    cfg, ref = compose_cfg(["experiment=fig6_integral"]), compose_cfg(["experiment=fig6"])
    assert cfg.name == "fig6_integral" and cfg.adaptive.enabled is False
    assert cfg.controller._target_ == "nnaug.linear.integral_controller"
    assert cfg.scenario == ref.scenario and cfg.plant == ref.plant and cfg.sim.t_final == ref.sim.t_final
    assert compose_cfg(["experiment=fig6_integral", "controller.K_i=2.5"]).controller.K_i == 2.5


def stuck_intervals(t, y, min_len=1.0, tol=1e-9):
    """``(t0, t1, y)`` of the intervals, at least ``min_len`` long, where ``y`` does not move."""
    still = np.r_[np.abs(np.diff(y)) < tol, False]
    out, k = [], 0
    while k < len(t):
        if still[k]:
            j = k
            while still[j]:
                j += 1
            if t[j] - t[k] >= min_len:
                out.append((t[k], t[j], y[k]))
            k = j
        k += 1
    return out


def test_fig6_integral_staircase_on_a_held_step(compose_cfg):
    cfg = compose_cfg(["experiment=fig6_integral", "sim.t_final=40.0", "scenario.command.period=1000.0"])
    p = prepare(cfg)
    traj, _ = simulate(p, simulator(p), adaptive=False)
    sig = traj.member(0).signals
    t, u_lc = sig["t"], sig["u_lc"]
    stuck = stuck_intervals(t, sig["y"])
    assert len(stuck) >= 3  # stick, slip, stick again: the error changes in steps
    errors = [abs(math.radians(20.0) - y) for _, _, y in stuck]
    assert errors[0] > math.radians(0.5) and min(errors[1:]) < 0.5 * errors[0]  # ... towards zero
    # while the disk sticks the integrator winds up: u_lc ramps at K1 b1 K_i / a1 times the error
    t0, t1, y0 = max(stuck, key=lambda s: s[1] - s[0])
    m = (t > t0 + 0.5 * (t1 - t0)) & (t < t1 - 0.05)
    slope = np.polyfit(t[m], u_lc[m], 1)[0]
    c = cfg.controller
    assert slope == pytest.approx(c.K1 * c.b1 * c.K_i / c.a1 * (math.radians(20.0) - y0), rel=0.02)
