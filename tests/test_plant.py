"""Plant (53): the continuous model, its one-step maps, and the stick/slip friction law.

References: the equations of motion written out by hand, the design brief's checked poles and
zeros, scipy ``expm``, python-control ``c2d``, RK4 written stage by stage, and the closed-form
motion of a free disk under Coulomb friction.
"""

import control as ct
import numpy as np
import pytest
import scipy.linalg as sl
import torch

from nnaug.linear import lead_controller
from nnaug.plant import TorsionalPendulum, residual_velocity

from helpers import DT, K_VT, LEAD_FIG6, LEAD_FIG7, J, grid, make_loop, rounding, run

# ----------------------------------------------------------------------------------------------
# continuous model


def test_continuous_is_equation_53():
    """x' = A x + B [delta, V_d, f] equals the three disks' equations of motion, unequal disks."""
    Js, K, Bd, K_vt, K_d = (0.011, 0.013, 0.017), 2.1, 0.003, 0.5, 0.07
    sys = TorsionalPendulum(J=Js, K=K, B=Bd, K_vt=K_vt, K_d=K_d).continuous()
    assert sys.input_labels == ["delta", "V_d", "f"]
    rng = np.random.default_rng(0)
    for _ in range(5):
        th, om = rng.normal(size=3), rng.normal(size=3)
        delta, V_d, f = rng.normal(size=3)
        acc = np.array([
            (K_d * V_d - Bd * om[0] - K * (th[0] - th[1])) / Js[0],
            (-Bd * om[1] + K * th[0] - 2 * K * th[1] + K * th[2]) / Js[1],
            (K_vt * delta + f - Bd * om[2] + K * (th[1] - th[2])) / Js[2],
        ])
        xdot = sys.A @ np.r_[th, om] + sys.B @ np.r_[delta, V_d, f]
        np.testing.assert_allclose(xdot, np.r_[om, acc], rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("disk", [3, 2])
def test_output_is_the_chosen_disk_angle(disk):
    sys = TorsionalPendulum(output_disk=disk).continuous()
    x = np.arange(1.0, 7.0)
    assert (sys.C @ x).item() == x[disk - 1]
    assert np.all(sys.D == 0)


def assert_roots_close(roots, expected, atol):
    """Same multiset of roots: each expected root matched to a distinct computed one."""
    roots, expected = list(np.asarray(roots)), np.asarray(expected, dtype=complex)
    assert len(roots) == len(expected)
    for r in expected:
        i = int(np.argmin([abs(x - r) for x in roots]))
        assert abs(roots[i] - r) < atol, (r, roots)
        roots.pop(i)


def test_poles_zeros_and_gains_of_identified_tf():
    """delta -> theta_3 with the default constants reproduces (54) (design.md section 2, checked)."""
    sys = TorsionalPendulum().continuous()
    A, B, C = sys.A, sys.B[:, :1], sys.C
    assert_roots_close(np.linalg.eigvals(A), [0, -0.1786, -0.0893 + 16.000j, -0.0893 - 16.000j,
                                              -0.0893 + 27.713j, -0.0893 - 27.713j], atol=2e-3)
    # transmission zeros: the finite generalised eigenvalues of the Rosenbrock pencil
    n = A.shape[0]
    pencil = np.block([[A, B], [C, np.zeros((1, 1))]])
    E = np.block([[np.eye(n), np.zeros((n, 1))], [np.zeros((1, n + 1))]])
    z = sl.eigvals(pencil, E)
    assert_roots_close(z[np.isfinite(z)], [-0.0893 + 9.888j, -0.0893 - 9.888j, -0.0893 + 25.888j,
                                           -0.0893 - 25.888j], atol=2e-3)

    def G(s):
        return (C @ np.linalg.solve(s * np.eye(n) - A, B)).item()
    # low frequency: K_n / (s (s + c)) with K_n = K_a / 3 = K_vt / (3 J); high frequency: K_vt / (J s^2)
    s = 1e-4j
    assert G(s) * s * (s + 0.1786) == pytest.approx(K_VT / (3 * J), rel=1e-3)
    assert G(s) * s * (s + 0.1786) == pytest.approx(13.49, rel=1e-3)
    s = 1e5j
    assert G(s) * s**2 == pytest.approx(K_VT / J, rel=1e-4)


# ----------------------------------------------------------------------------------------------
# one-step maps


def rk4_stage_by_stage(A, B, h):
    """One classical RK4 step of x' = A x + B w, w held: returns (Phi, Gamma) column by column."""
    n, m = B.shape

    def step(x, w):
        f = lambda x_: A @ x_ + B @ w  # noqa: E731
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    Phi = np.column_stack([step(np.eye(n)[:, i], np.zeros(m)) for i in range(n)])
    Gam = np.column_stack([step(np.zeros(n), np.eye(m)[:, j]) for j in range(m)])
    return Phi, Gam


def exact_zoh(A, B, h):
    """Exact ZOH sampling from scipy's expm of the block matrix [[A, B], [0, 0]] h."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A * h, B * h
    E = sl.expm(M)
    return E[:n, :n], E[:n, n:]


@pytest.mark.parametrize("h", [1e-3, 4e-3])
def test_rk4_map_is_rk4_stage_by_stage(h):
    plant = TorsionalPendulum(integrator="rk4")
    sysc, sysd = plant.continuous(), plant.discrete(h)
    Phi, Gam = rk4_stage_by_stage(sysc.A, sysc.B, h)
    np.testing.assert_allclose(sysd.A, Phi, rtol=1e-13, atol=rounding(Phi))
    np.testing.assert_allclose(sysd.B, Gam, rtol=1e-12, atol=rounding(Gam))
    np.testing.assert_array_equal(sysd.C, sysc.C)
    assert sysd.dt == h


def test_rk4_map_vs_c2d_local_error_is_fifth_order():
    """RK4 and exact ZOH differ by O(h^5) per step: small, and halving h divides it by ~32."""
    plant = TorsionalPendulum(integrator="rk4")
    sysc = plant.continuous()
    errs = []
    for h in (4e-3, 2e-3, 1e-3):
        rk, ex = plant.discrete(h), ct.c2d(sysc, h, "zoh")
        errs.append(max(np.abs(rk.A - ex.A).max(), np.abs(rk.B - ex.B).max() / np.abs(ex.B).max()))
    # leading term of the error: (A h)^5 / 5!; the entries of A h reach 2K/J h = 0.5 at h = 1e-3, its
    # spectral radius 27.7 h: a few 1e-9 at h = 1e-3
    assert errs[-1] < 1e-8
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    np.testing.assert_allclose(orders, 5.0, atol=0.15)


def test_zoh_map_is_exact_sampling():
    plant = TorsionalPendulum(integrator="zoh")
    sysc, sysd = plant.continuous(), plant.discrete(DT)
    Phi, Gam = exact_zoh(sysc.A, sysc.B, DT)
    np.testing.assert_allclose(sysd.A, Phi, rtol=1e-12, atol=rounding(Phi))
    np.testing.assert_allclose(sysd.B, Gam, rtol=1e-10, atol=rounding(Gam))


def test_unknown_integrator_is_rejected():
    with pytest.raises(ValueError, match="integrator"):
        TorsionalPendulum(integrator="euler").discrete(DT)


# ----------------------------------------------------------------------------------------------
# friction law


def piecewise_residual(v, v_c, v_s):
    """The documented law: 0 if |v| <= v_s, else v - v_c sign(v)."""
    return 0.0 if abs(v) <= v_s else v - v_c * np.sign(v)


@pytest.mark.parametrize("v", [0.0, 0.3, -0.3, 0.5, -0.5, 0.7999999, 0.8, -0.8, 0.8000001, -0.8000001, 1.0,
                               -1.0, 3.7, -12.0])
def test_residual_velocity_branches(v):
    v_c, v_s = 0.5, 0.8
    out = residual_velocity(torch.tensor([v], dtype=torch.float64), v_c, v_s).item()
    assert out == pytest.approx(piecewise_residual(v, v_c, v_s), abs=rounding(v, v_s))


def test_residual_velocity_vectorised_and_equal_levels():
    rng = np.random.default_rng(1)
    v = rng.normal(scale=2.0, size=(7, 5))
    for v_c, v_s in [(0.5, 0.8), (0.6, 0.6), (0.0, 0.4)]:
        out = residual_velocity(torch.as_tensor(v), v_c, v_s).numpy()
        ref = np.vectorize(piecewise_residual)(v, v_c, v_s)
        np.testing.assert_allclose(out, ref, rtol=0, atol=rounding(v))


def free_disk_loop(integrator, coulomb=0.0015, stiction=0.002, gain=1.0):
    """Disk 3 alone (no shafts, no viscous damping) under a static controller u = gain (y_c - y)."""
    plant = TorsionalPendulum(coulomb=coulomb, stiction=stiction, integrator=integrator)
    # no shafts and no damping: a test device, not a configuration (the constructor's rules refuse K = 0)
    plant.K, plant.B = 0.0, 0.0
    # (s + 1)/(s + 1): a static gain with python-control's realisation of a lead
    return make_loop(plant=plant, controller=lead_controller(K1=gain, a1=1.0, b1=1.0))


def stick_slip_profile(t, f_c, f_s):
    """Torque profile and the closed-form angle of a free disk of inertia J from rest.

    [0, 0.5): 0.9 f_s (below the static level: stays at rest); [0.5, 1.0): 2.5 f_s (slides,
    accelerating at (2.5 f_s - f_c)/J); then no torque: decelerates at f_c/J until it stops at
    t_s; from t_s + 0.2 on: -0.9 f_s (stays at rest again).
    """
    t0, t1 = 0.5, 1.0
    acc, dec = (2.5 * f_s - f_c) / J, f_c / J
    v1, th1 = acc * (t1 - t0), acc * (t1 - t0) ** 2 / 2
    t_s, th_s = t1 + v1 / dec, th1 + v1**2 / (2 * dec)
    tau = np.where(t < t0, 0.9 * f_s, np.where(t < t1, 2.5 * f_s, 0.0))
    tau = np.where(t >= t_s + 0.2, -0.9 * f_s, tau)
    theta = np.where(t < t0, 0.0, np.where(t < t1, acc * (t - t0) ** 2 / 2,
                                           np.where(t < t_s, th1 + v1 * (t - t1) - dec * (t - t1) ** 2 / 2, th_s)))
    return tau, theta, t_s, th_s


@pytest.mark.parametrize("integrator", ["rk4", "zoh"])
def test_free_disk_sticks_slides_and_decelerates_at_coulomb_level(integrator):
    """Closed form of a free disk with Coulomb + static friction.

    The command is chosen so that, if the disk follows the closed-form angle, the static
    controller applies exactly the planned torque: y_c = theta(t) + tau(t) / (K_vt gain).
    """
    f_c, f_s, gain = 0.0015, 0.002, 1.0
    loop = free_disk_loop(integrator, f_c, f_s, gain)
    t = grid(3.0)
    tn = t.numpy()
    tau, theta, t_s, th_s = stick_slip_profile(tn, f_c, f_s)
    sig, traj = run(loop, t, torch.as_tensor(theta + tau / (K_VT * gain)))
    y, u = sig["y"], sig["u"]
    assert traj.status == ["ok"]
    # at rest under 0.9 f_s: the position is constant to machine precision (free: 0.5 * 0.9 f_s/J t^2 = 22 mrad)
    rest = tn < 0.5
    assert np.max(np.abs(y[rest])) <= rounding(theta)  # to rounding of the motion it would have
    np.testing.assert_allclose(u[rest], 0.9 * f_s / K_VT, rtol=1e-12)
    # sliding (accelerating, then decelerating at f_c / J): the closed form at every sample
    slide = (tn >= 0.5) & (tn < t_s - 2 * DT)
    np.testing.assert_allclose(y[slide], theta[slide], rtol=0, atol=1e-12)
    # v(t) = v1 - (f_c/J)(t - 1) while decelerating: central differences are exact on a quadratic
    dec = (tn >= 1.0 + 2 * DT) & (tn < t_s - 2 * DT)
    v = np.gradient(y, DT)
    v1 = (2.5 * f_s - f_c) / J * 0.5
    np.testing.assert_allclose(v[dec], v1 - f_c / J * (tn[dec] - 1.0), rtol=0, atol=1e-9)
    # it stops where the closed form says, to within the one-step stick band v_s dt ~ f_s dt^2 / J
    stopped = tn > t_s + 2 * DT
    assert np.abs(y[stopped] - th_s).max() < 10 * f_s * DT**2 / J
    # and stays there, also under -0.9 f_s, to machine precision
    assert np.ptp(y[stopped]) <= rounding(th_s)
    late = tn > t_s + 0.3
    np.testing.assert_allclose(u[late], -0.9 * f_s / K_VT - gain * (y[late] - th_s), rtol=1e-9)
    assert np.abs(u[late] + 0.9 * f_s / K_VT).max() < gain * 10 * f_s * DT**2 / J


def test_disk_in_chain_at_rest_below_static_level_stays_at_rest():
    """The lead loop on the three-disk chain with a small step: the torque K_vt u stays below the
    static level, so disk 3 (and with it the whole chain) does not move, for 3000 steps."""
    loop = make_loop(plant=TorsionalPendulum(coulomb=0.0015, stiction=0.002),
                     controller=lead_controller(**LEAD_FIG6))
    t = grid(3.0)
    step = 0.005  # rad; the largest torque is K_vt K1 step = 1.4e-3 N m < 2e-3
    sig, _ = run(loop, t, torch.full_like(t, step))
    torque = K_VT * sig["u"]
    assert np.max(np.abs(torque)) < 0.002
    assert np.max(np.abs(torque)) > 0.5 * 0.002  # not a trivial zero input
    assert np.max(np.abs(sig["y"])) <= rounding(step)
    # a larger step exceeds the static level and moves it
    sig2, _ = run(loop, t, torch.full_like(t, 4 * step))
    assert np.max(np.abs(sig2["y"])) > 1e-3


def reference_plant_with_friction(plant, dt, delta, V_d):
    """Independent numpy simulation of the sampled plant with the documented friction law.

    One step: x_free = Phi x + Gamma [delta, V_d, 0]; v = x_free[5]; the friction torque held
    over the step is f = (v+ - v)/g with v+ = residual_velocity-law(v), g = Gamma[5, f].
    """
    sysc = plant.continuous()
    if plant.integrator == "zoh":
        Phi, Gam = exact_zoh(sysc.A, sysc.B, dt)
    else:
        Phi, Gam = rk4_stage_by_stage(sysc.A, sysc.B, dt)
    g = Gam[5, 2]
    v_c, v_s = plant.coulomb * g, plant.stiction * g
    x = np.zeros(6)
    y = np.empty(len(delta))
    for k in range(len(delta)):
        y[k] = x[plant.output_disk - 1]
        x = Phi @ x + Gam[:, 0] * delta[k] + Gam[:, 1] * V_d[k]
        v = x[5]
        x = x + (piecewise_residual(v, v_c, v_s) - v) / g * Gam[:, 2]
    return y


@pytest.mark.parametrize("integrator", ["rk4", "zoh"])
def test_loop_plant_with_friction_matches_reference(integrator):
    """y of the loop (adaptive element on, friction, disturbance) equals the reference plant driven
    by the recorded control delta and the disturbance V_d."""
    plant = TorsionalPendulum(coulomb=0.0015, stiction=0.002, integrator=integrator)
    loop = make_loop(plant=plant, controller=lead_controller(**LEAD_FIG7))
    t = grid(3.0)
    tn = t.numpy()
    y_c = torch.as_tensor(np.where((tn >= 0.5) & (tn < 2.0), 0.2, -0.05))
    V_d = 0.4 * (torch.sin(t) + torch.sin(3 * t) + torch.sin(15.7 * t))
    sig, _ = run(loop, t, y_c, V_d, adaptive=lambda t: t >= 0.3)
    y_ref = reference_plant_with_friction(plant, DT, sig["delta"], V_d.numpy())
    assert np.ptp(y_ref) > 0.1
    np.testing.assert_allclose(sig["y"], y_ref, rtol=0, atol=1e-10)


@pytest.mark.parametrize("stiction", [0.001, 0.0])
def test_coulomb_friction_is_applied_whatever_the_static_level(stiction):
    """With coulomb > 0 a sliding disk decelerates at f_c / J. ``stiction`` below ``coulomb`` is
    physically a static level of ``coulomb``; it must not switch Coulomb friction off (or it must be
    rejected as invalid).

    BUG: TorsionalPendulum.has_friction tests ``stiction > 0`` only, so ``plant.stiction=0`` with
    ``plant.coulomb > 0`` silently simulates no friction at all, while ``stiction=0.001`` applies it.
    """
    f_c = 0.0015
    try:
        loop = free_disk_loop("rk4", coulomb=f_c, stiction=stiction)
    except ValueError:
        return  # rejecting stiction < coulomb is an acceptable answer too
    t = grid(1.2)  # it would stop at t = 1.25 s
    tn = t.numpy()
    # push at 2.5 f_c for 0.5 s, then no torque: decelerates at f_c/J (closed form)
    acc, dec = 1.5 * f_c / J, f_c / J
    v1, th1 = acc * 0.5, acc * 0.125
    theta = np.where(tn < 0.5, acc * tn**2 / 2, th1 + v1 * (tn - 0.5) - dec * (tn - 0.5) ** 2 / 2)
    tau = np.where(tn < 0.5, 2.5 * f_c, 0.0)
    sig, _ = run(loop, t, torch.as_tensor(theta + tau / K_VT))
    np.testing.assert_allclose(sig["y"], theta, atol=1e-9,
                               err_msg=f"coulomb={f_c}, stiction={stiction}: disk 3 does not feel Coulomb friction")
