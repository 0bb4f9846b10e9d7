"""The linear blocks (nnaug.linear): transfer functions against their formulas, the design numbers
of design.md section 3 (checked there with python-control), exact ZOH sampling against scipy's
``expm``, and the ColumnFilter against python-control's response of the sampled filter.
"""

import control as ct
import numpy as np
import pytest
import scipy.linalg as sl
import torch

from nnaug.linear import (
    ColumnFilter,
    discretise,
    error_compensator,
    lead_controller,
    nominal_loop,
    plant_model,
    relative_degree,
    spr_filter,
)
from nnaug.plant import TorsionalPendulum

from helpers import C_MODEL, DT, K_N, K_SHAFT, K_VT, LEAD_FIG6, LEAD_FIG7, J, rounding

W = np.array([0.03, 0.3, 1.0, 2.9, 10.0, 16.0, 41.0, 300.0])  # rad/s
S = 1j * W


def freq(sys, out=0, inp=0, s=S):
    """Frequency response of one channel at the points s, computed here from A, B, C, D."""
    A, B, C, D = sys.A, sys.B[:, inp:inp + 1], sys.C[out:out + 1], sys.D[out, inp]
    n = A.shape[0]
    return np.array([(C @ np.linalg.solve(x * np.eye(n) - A, B)).item() + D for x in s])


def test_plant_model_is_eq_55():
    m = plant_model(K_n=K_N, c=C_MODEL)
    G = K_N / (S * (S + C_MODEL))
    np.testing.assert_allclose(freq(m, 0), G, rtol=1e-12)  # y_m
    np.testing.assert_allclose(freq(m, 1), G, rtol=1e-12)  # x_m[0] = y_m
    np.testing.assert_allclose(freq(m, 2), S * G, rtol=1e-12)  # x_m[1] = dy_m/dt
    assert m.output_labels == ["y_m", "x_m[0]", "x_m[1]"]


def test_relative_degree():
    assert relative_degree(plant_model()) == (2, pytest.approx(K_N, rel=1e-14))
    # collocated plant: d^2 theta_3/dt^2 = K_vt/J delta + ..., so r = 2 and D_r = K_vt / J = 40.46
    r, D_r = relative_degree(TorsionalPendulum(output_disk=3).continuous())
    assert r == 2 and D_r == pytest.approx(K_VT / J, rel=1e-12)
    assert D_r == pytest.approx(40.46, abs=0.01)
    # middle disk: delta reaches theta_2 through one shaft, so r = 4 and D_r = K K_vt / J^2
    r, D_r = relative_degree(TorsionalPendulum(output_disk=2).continuous())
    assert r == 4 and D_r == pytest.approx(K_SHAFT * K_VT / J**2, rel=1e-12)
    with pytest.raises(ValueError):
        relative_degree(ct.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[0.0, 0.0]], 0))


@pytest.mark.parametrize("lead", [LEAD_FIG6, LEAD_FIG7, dict(K1=2.0, a1=3.0, b1=0.5)])
def test_lead_controller_is_eq_57(lead):
    sys = lead_controller(**lead)
    G = lead["K1"] * (S + lead["b1"]) / (S + lead["a1"])
    np.testing.assert_allclose(freq(sys), G, rtol=1e-12)
    assert sys.input_labels == ["e"] and sys.output_labels == ["u_lc"]


def test_error_compensator_is_eq_58():
    dc, ad = error_compensator()
    np.testing.assert_allclose(freq(dc), 427 * (S + 3.44) / (S + 42.6), rtol=1e-12)
    np.testing.assert_allclose(freq(ad), 40 * (S + 5) / (S + 42.6), rtol=1e-12)
    assert dc.output_labels == ["nu_dc"] and ad.output_labels == ["y_ad"]


def test_error_dynamics_and_spr_condition():
    """design.md section 3: error-dynamics poles -30.0, -6.30 +- 3.04j, and G(s) T(s) SPR."""
    dc, ad = error_compensator()
    # error dynamics on the double integrator: s^2 ytilde = -nu_dc
    err = ct.feedback(ct.tf([1.0], [1.0, 0.0, 0.0]), ct.ss2tf(dc))
    poles = np.sort_complex(err.poles())
    np.testing.assert_allclose(poles, np.sort_complex([-30.0, -6.30 + 3.04j, -6.30 - 3.04j]), atol=0.01)
    # ytilde_ad / (delta - nu_ad) = ad / (s^2 + dc); times T(s) = s + 1, the inverse of the SPR filter:
    # G T = 40 (s + 5)(s + 1) / (s^3 + 42.6 s^2 + 427 s + 1469), positive real part for all w > 0
    s = 1j * np.logspace(-3, 4, 2000)
    GT = freq(ad, s=s) / (s**2 + freq(dc, s=s)) / freq(spr_filter(), s=s)
    np.testing.assert_allclose(GT, 40 * (s + 5) * (s + 1) / (s**3 + 42.6 * s**2 + 427 * s + 1468.88), rtol=1e-10)
    assert np.all(GT.real > 0)


@pytest.mark.parametrize("T", [(1.0, 1.0), (1.0, 3.0, 2.0), (2.0, 1.0)])
def test_spr_filter(T):
    sys = spr_filter(T)
    np.testing.assert_allclose(freq(sys), 1.0 / np.polyval(T, S), rtol=1e-12)


@pytest.mark.parametrize("lead, omega_n, zeta", [(LEAD_FIG6, 3.006, 0.798), (LEAD_FIG7, 5.0, 0.8)])
def test_nominal_loop_is_the_designed_second_order(lead, omega_n, zeta):
    """With b1 = c the lead's zero cancels the model pole: y_nom/y_c = K1 K_n / (s^2 + a1 s + K1 K_n)."""
    sys = nominal_loop(plant_model(), lead_controller(**lead))
    wn2 = lead["K1"] * K_N
    np.testing.assert_allclose(freq(sys), wn2 / (S**2 + lead["a1"] * S + wn2), rtol=1e-9)
    assert np.sqrt(wn2) == pytest.approx(omega_n, abs=1e-3)
    assert lead["a1"] / (2 * np.sqrt(wn2)) == pytest.approx(zeta, abs=1e-3)
    assert sys.input_labels == ["y_c"] and sys.output_labels == ["y_nom"]


def test_nominal_loop_general():
    model, lead = plant_model(K_n=10.0, c=0.5), lead_controller(K1=1.3, a1=6.0, b1=0.2)
    L = 1.3 * (S + 0.2) / (S + 6.0) * 10.0 / (S * (S + 0.5))
    np.testing.assert_allclose(freq(nominal_loop(model, lead)), L / (1 + L), rtol=1e-9)


@pytest.mark.parametrize("lead, crossover, pm", [(LEAD_FIG6, 1.77, 69.8), (LEAD_FIG7, 2.93, 69.9)])
def test_lead_margins_on_the_model(lead, crossover, pm):
    """Crossover and phase margin of the lead on the model (design.md section 3, checked)."""
    gm, pm_, wg, wc = ct.margin(ct.series(lead_controller(**lead), plant_model()[0, 0]))
    assert wc == pytest.approx(crossover, abs=0.01)
    assert pm_ == pytest.approx(pm, abs=0.1)


def blocks():
    dc, ad = error_compensator()
    return [plant_model(), lead_controller(**LEAD_FIG6), dc, ad, spr_filter(), spr_filter((1.0, 3.0, 2.0)),
            nominal_loop(plant_model(), lead_controller(**LEAD_FIG7))]


@pytest.mark.parametrize("i", range(7))
def test_discretise_is_exact_zoh(i):
    sys = blocks()[i]
    d = discretise(sys, DT)
    n, m = sys.B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = sys.A * DT, sys.B * DT
    E = sl.expm(M)
    np.testing.assert_allclose(d.A, E[:n, :n], rtol=1e-12, atol=rounding(E[:n, :n]))
    np.testing.assert_allclose(d.B, E[:n, n:], rtol=1e-10, atol=rounding(E[:n, n:]))
    np.testing.assert_array_equal(d.C, sys.C)
    np.testing.assert_array_equal(d.D, sys.D)
    assert d.dt == DT
    assert d.input_labels == sys.input_labels and d.output_labels == sys.output_labels and d.name == sys.name


@pytest.mark.parametrize("T", [(1.0, 1.0), (1.0, 3.0, 2.0), (0.5, 2.0)])
def test_column_filter_vs_forced_response(T):
    """Each column of the ColumnFilter is python-control's response of c2d(T^-1(s))."""
    sysd = ct.c2d(spr_filter(T), DT, "zoh")
    filt = ColumnFilter(discretise(spr_filter(T), DT))
    B_, m, n_steps = 2, 4, 1500
    rng = np.random.default_rng(3)
    t = np.arange(n_steps) * DT
    u = np.sin(np.outer(np.arange(1, B_ * m + 1), t) * 3.1).reshape(B_, m, n_steps) + rng.normal(size=(B_, m, n_steps))
    z = filt.initial(torch.zeros(B_, m, dtype=torch.float64))
    y = np.empty_like(u)
    for k in range(n_steps):
        y[:, :, k] = filt.output(z).numpy()  # a view for a first-order filter: copied here
        z = filt.step(z, torch.as_tensor(u[:, :, k]))
    for b in range(B_):
        for j in range(m):
            ref = np.asarray(ct.forced_response(sysd, t, u[b, j]).outputs)
            np.testing.assert_allclose(y[b, j], ref, rtol=1e-11, atol=1e-13)


def test_column_filter_rejects_feedthrough():
    with pytest.raises(ValueError):
        ColumnFilter(discretise(ct.tf2ss(ct.tf([1.0, 2.0], [1.0, 1.0])), DT))
