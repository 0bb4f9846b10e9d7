"""The design helper (nnaug.design): the error compensator reproduces its characteristic polynomial, the
constructive T(s) makes G(s)T(s) = k P'/P SPR (frequency test and the partial-fraction identity),
the SPR test accepts the paper's eq. (58) design and rejects non-SPR ones with a one-line reason,
and the Hydra options build the same blocks."""

import control as ct
import numpy as np
import pytest
from hydra.utils import instantiate

from nnaug.design import (
    CompensatorDesign,
    compensator_spr_test,
    design_compensator,
    designed_spr_filter,
    error_base,
    filter_polynomial,
    poles_from,
    split,
    spr_test,
)
from nnaug.linear import error_compensator, middle_disk_model, plant_model, spr_filter

from helpers import rounding

#: eq. (58): P = s^3 + 42.6 s^2 + 427 s + 427 * 3.44, N_ad = 40 (s + 5), T = s + 1
P58 = np.array([1.0, 42.6, 427.0, 427.0 * 3.44])
W = np.logspace(-3, 4, 2000)

FIG12_POLES = [-15.0, -18.06, -21.74, -26.18, -31.52, -37.94, -45.68, -55.0]


def as_spec(roots):
    """Roots as a configuration list: a real pole, or [re, im] once per conjugate pair."""
    return [float(z.real) if abs(z.imag) < 1e-12 else [float(z.real), float(z.imag)] for z in roots if z.imag >= 0]


def re_gt(num, den, w=W):
    return (np.polyval(num, 1j * w) / np.polyval(den, 1j * w)).real


def test_poles_from_configuration_list():
    p = poles_from([-30.0, [-6.3, 3.04], [-2.0, 0.0]])
    assert sorted(p.tolist(), key=lambda z: (z.real, z.imag)) == [-30, -6.3 - 3.04j, -6.3 + 3.04j, -2]


@pytest.mark.parametrize("r", [1, 2, 4])
def test_split_reproduces_P(r):
    P = np.real(np.poly([-1.0, -2.0, -3.0, -5.0, -8.0, -13.0, -21.0][: 2 * r]))
    models = {2: plant_model(), 4: middle_disk_model()}
    for base in [error_base(r)] + ([error_base(r, models[r])] if r in models else []):
        D_dc, N_dc = split(P, base)
        assert D_dc[0] == 1.0 and len(N_dc) == len(base) - 1
        np.testing.assert_allclose(np.polyadd(np.polymul(base, D_dc), N_dc), P, rtol=1e-12)


def test_error_base():
    np.testing.assert_array_equal(error_base(3), [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(error_base(2, plant_model(c=0.5)), [1.0, 0.5, 0.0], atol=rounding([1.0, 0.5]))
    with pytest.raises(ValueError, match="no finite zeros"):
        error_base(2, middle_disk_model())


def test_design_of_eq_58_poles_reproduces_its_compensator():
    d = design_compensator(as_spec(np.roots(P58)), r=2, k=40.0)
    np.testing.assert_allclose(d.P, P58, rtol=1e-12)
    np.testing.assert_allclose(d.D_dc, [1.0, 42.6], rtol=1e-12)
    np.testing.assert_allclose(d.N_dc, [427.0, 427.0 * 3.44], rtol=1e-12)
    # T: the slowest root of P' = 3 s^2 + 85.2 s + 427, T(0) = 1; N_ad leads with k
    slow = max(np.roots(np.polyder(P58)).real)
    np.testing.assert_allclose(np.roots(d.T), [slow], rtol=1e-12)
    assert d.T[-1] == 1.0 and d.N_ad[0] == 40.0


@pytest.mark.parametrize("poles, r, model", [
    (FIG12_POLES, 4, middle_disk_model()),
    ([-3.0, -4.0, -5.0, -6.0, -8.0, -10.0, -12.0], 4, None),
    ([-30.0, [-6.3, 3.04]], 2, None),
    ([-2.0, [-3.0, 4.0], -9.0, [-5.0, 1.0]], 3, None),
])
def test_designed_GT_is_k_P_prime_over_P_and_SPR(poles, r, model):
    d = design_compensator(poles, r=r, k=7.0, model=model)
    assert isinstance(d, CompensatorDesign) and len(d.T) == r and d.T[-1] == pytest.approx(1.0)
    assert np.roots(d.D_dc).real.max() < 0 and np.roots(d.T).real.max() < 0
    # the roots of P' are shared out: T the r - 1 slowest, N_ad the others
    roots = sorted(np.roots(np.polyder(d.P)), key=abs)
    np.testing.assert_allclose(sorted(np.r_[np.roots(d.T), np.roots(d.N_ad)], key=abs), roots, rtol=1e-6)
    if np.isreal(roots).all():
        np.testing.assert_allclose(sorted(np.roots(d.T), key=abs), roots[:r - 1], rtol=1e-6)
    # G T = N_ad T / P = c P'/P = c sum 1/(s - p_i): Re > 0 everywhere, w^2 Re -> -c sum Re p_i
    num = np.polymul(d.N_ad, d.T)
    c = num[0] / len(d.P[1:])
    p = poles_from(poles)
    gt = c * np.sum(1.0 / (1j * W[:, None] - p), axis=1)
    np.testing.assert_allclose(np.polyval(num, 1j * W) / np.polyval(d.P, 1j * W), gt, rtol=1e-6)
    assert (re_gt(num, d.P) > 0).all()
    res = d.spr_test()
    assert res and res.passed and res.relative_degree == 1 and res.min_re > 0
    assert res.high_frequency == pytest.approx(-c * p.real.sum(), rel=1e-6)
    # the loop's blocks give the same verdict
    assert compensator_spr_test(d.compensator(), d.spr(), r, model).passed


def test_designed_spr_filter_is_the_designs_T():
    model = middle_disk_model()
    d = design_compensator(FIG12_POLES, r=4, k=1.0, model=model)
    f = designed_spr_filter(d.compensator(), 4, model)
    np.testing.assert_allclose(np.sort(ct.poles(f).real), np.sort(np.roots(d.T).real), rtol=1e-6)
    np.testing.assert_allclose(ct.dcgain(f), 1.0, rtol=1e-9)


def test_spr_test_accepts_eq_58():
    num = np.polymul([40.0, 200.0], [1.0, 1.0])
    res = spr_test(num, P58)
    assert res.passed and res.reason.startswith("SPR") and res.relative_degree == 1
    assert (re_gt(num, P58) > 0).all() and res.min_re > 0
    assert res.high_frequency == pytest.approx(40 * 42.6 - 240)  # b0 a1 - b1
    assert compensator_spr_test(error_compensator(), spr_filter(), 2).passed


@pytest.mark.parametrize("num, den, reason", [
    (np.polymul([40.0, -200.0], [1.0, 1.0]), P58, "Re GT(jw) = "),           # N_ad with a zero in the RHP
    ([40.0, 200.0], P58, "relative degree 2"),                              # no T(s) for r = 2
    ([1.0, 1.0], [1.0, -2.0, 1.0], "not Hurwitz"),
    ([-1.0, -1.0], [1.0, 2.0, 1.0], "high-frequency gain"),
    ([1.0, 3.0], [1.0, 2.0, 1.0], "Re GT(jw) = "),                           # w^2 Re GT -> b0 a1 - b1 = -1
    ([1.0, 2.0, 3.0], [1.0, 1.0], "relative degree -1"),
])
def test_spr_test_rejects_with_one_line_reason(num, den, reason):
    res = spr_test(num, den)
    assert not res and reason in res.reason and "\n" not in res.reason
    if res.relative_degree == 1 and np.isfinite(res.high_frequency):
        assert res.high_frequency == pytest.approx(num[0] * den[1] / den[0] ** 2 - num[1] / den[0])
    with pytest.raises(ValueError, match=reason.replace("^", r"\^").replace("(", r"\(").replace(")", r"\)")):
        res.require()


def test_compensator_spr_test_rejects_a_non_spr_filter_pairing():
    res = compensator_spr_test(error_compensator(num_ad=[40.0, -200.0]), spr_filter(), 2)
    assert not res.passed and "Re GT(jw)" in res.reason
    assert not compensator_spr_test(error_compensator(), spr_filter([1.0, 1.0, 1.0]), 2).passed  # degree too high


@pytest.mark.parametrize("poles, r, model, match", [
    ([-1.0, -2.0], 2, None, "need r \\+ n_dc"),
    ([-1.0, 2.0, -3.0], 2, None, "open left half-plane"),
    ([-1.0, -1.1, -1.2, -1.3, -1.4, -1.5, -1.6], 4, middle_disk_model(), "D_dc.*not Hurwitz"),
    ([[-1.0, 1.0], [-1.0, 2.0], [-1.0, 3.0], -1.0], 4, None, "conjugate pairs only"),
])
def test_design_says_why_it_cannot(poles, r, model, match):
    with pytest.raises(ValueError, match=match):
        design_compensator(poles, r=r, model=model)
    with pytest.raises(ValueError, match="k = 0"):
        design_compensator([-1.0, -2.0, -3.0], r=2, k=0.0)


def test_filter_polynomial_keeps_conjugate_pairs_whole():
    # P' of these poles: a slow real root, then a pair: r - 1 = 2 takes the pair only if it fits
    P = np.real(np.poly(poles_from([-1.0, [-2.0, 6.0], -10.0, -20.0])))
    T = filter_polynomial(P, 3)
    assert len(T) == 3 and np.isreal(T).all() and T[-1] == 1.0
    assert np.isin(np.round(np.roots(T), 6), np.round(np.roots(np.polyder(P)), 6)).all()


def test_hydra_options_build_the_designed_blocks(compose_cfg):
    cfg = compose_cfg(["compensator=designed", "spr=designed"])
    comp, spr = instantiate(cfg.compensator), instantiate(cfg.spr)
    d = design_compensator([-30.0, [-6.3, 3.04]], r=2, k=40.0)
    for got, want in zip(comp, d.compensator()):
        np.testing.assert_allclose(ct.frequency_response(got, W[::100]).complex,
                                   ct.frequency_response(want, W[::100]).complex, rtol=1e-9)
    np.testing.assert_allclose(ct.poles(spr), np.roots(d.T), rtol=1e-9)
    assert compensator_spr_test(comp, spr, 2).passed
    cfg12 = compose_cfg(["experiment=fig12"])
    comp, spr, model = instantiate(cfg12.compensator), instantiate(cfg12.spr), instantiate(cfg12.model)
    assert compensator_spr_test(comp, spr, cfg12.checks.r, model).passed
    assert ct.poles(spr).size == cfg12.checks.r - 1
