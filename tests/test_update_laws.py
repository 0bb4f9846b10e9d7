"""sigma-modification (31) sampled with the training term held: closed-form solutions of
W' = -Gamma (q + sigma W) for a held q = y_ad phi_f."""

import inspect

import numpy as np
import pytest
import torch

from nnaug.update_laws import SigmaModification

DT = 1e-3


def coefficients(law, dt):
    """``(a, c)`` with W+ = a W - c y_ad phi_f, as arrays (B or 1, 1).

    ``coefficients`` is being reworked (``coefficients(dt) -> (a, c)``, formerly
    ``coefficients(dt, dtype, device) -> (a, -c)``); both are accepted.
    """
    params = inspect.signature(law.coefficients).parameters
    if len(params) == 1:
        a, c = law.coefficients(dt)
    else:
        a, neg_c = law.coefficients(dt, torch.float64, "cpu")
        c = -neg_c
    return np.atleast_2d(np.asarray(a, dtype=float)), np.atleast_2d(np.asarray(c, dtype=float))


def stepper(law, dt, batch):
    """One sample of the law, ``W -> W+``, through ``SigmaModification.step`` (either API)."""
    if hasattr(law, "prepare"):
        law.prepare(dt, batch)
        return lambda W, y_ad, phi_f: law.step(W, y_ad, phi_f, out=torch.empty_like(W))
    a, neg_c = law.coefficients(dt, torch.float64, "cpu")
    return lambda W, y_ad, phi_f: law.step(W, y_ad, phi_f, a, neg_c, out=torch.empty_like(W))


@pytest.mark.parametrize("gamma, sigma", [(100.0, 0.5), (2.0, 1.0), (10.0, 0.05)])
def test_coefficients_closed_form(gamma, sigma):
    a, c = coefficients(SigmaModification(gamma, sigma), DT)
    assert a.item() == pytest.approx(np.exp(-gamma * sigma * DT), rel=1e-14)
    assert c.item() == pytest.approx((1 - np.exp(-gamma * sigma * DT)) / sigma, rel=1e-12)


@pytest.mark.parametrize("gamma, sigma, n", [(100.0, 0.5, 100), (2.0, 1.0, 1000), (40.0, 0.05, 3000)])
def test_pure_leakage_is_exponential_decay(gamma, sigma, n):
    """phi_f = 0: W(t) = W0 exp(-Gamma sigma t) exactly at the samples."""
    step = stepper(SigmaModification(gamma, sigma), DT, 1)
    W0 = torch.as_tensor(np.random.default_rng(0).normal(size=(1, 78)))
    W, zero_y, zero_phi = W0.clone(), torch.ones(1, 1, dtype=torch.float64), torch.zeros(1, 78, dtype=torch.float64)
    for k in range(1, n + 1):
        W = step(W, zero_y, zero_phi)
        if k % 50 == 0 or k == n:
            np.testing.assert_allclose(W.numpy(), W0.numpy() * np.exp(-gamma * sigma * k * DT), rtol=1e-11)


def test_per_member_gains():
    gamma, sigma = [50.0, 100.0, 200.0], [0.5, 0.25, 1.0]
    law = SigmaModification(gamma=gamma, sigma=sigma)
    a, c = coefficients(law, DT)
    assert a.shape == (3, 1)
    np.testing.assert_allclose(a[:, 0], np.exp(-np.multiply(gamma, sigma) * DT), rtol=1e-14)
    step = stepper(law, DT, 3)
    rng = np.random.default_rng(1)
    W0 = rng.normal(size=(3, 10))
    q_y, q_phi = rng.normal(size=(3, 1)), rng.normal(size=(3, 10))
    W = torch.as_tensor(W0)
    n = 400
    for _ in range(n):
        W = step(W, torch.as_tensor(q_y), torch.as_tensor(q_phi))
    g, s = np.array(gamma)[:, None], np.array(sigma)[:, None]
    e = np.exp(-g * s * n * DT)
    ref = W0 * e - q_y * q_phi / s * (1 - e)
    np.testing.assert_allclose(W.numpy(), ref, rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("gamma, sigma", [(100.0, 0.5), (30.0, 2.0)])
def test_held_training_term_closed_form(gamma, sigma):
    """q = y_ad phi_f constant: W(t) = W0 e^{-Gamma sigma t} - q/sigma (1 - e^{-Gamma sigma t})."""
    step = stepper(SigmaModification(gamma, sigma), DT, 2)
    rng = np.random.default_rng(5)
    W0, y_ad, phi_f = rng.normal(size=(2, 6)), rng.normal(size=(2, 1)), rng.uniform(size=(2, 6))
    W = torch.as_tensor(W0)
    for k in range(1, 301):
        W = step(W, torch.as_tensor(y_ad), torch.as_tensor(phi_f))
        e = np.exp(-gamma * sigma * k * DT)
        np.testing.assert_allclose(W.numpy(), W0 * e - y_ad * phi_f / sigma * (1 - e), rtol=1e-10, atol=1e-13)


def test_no_leakage_is_pure_integration():
    """sigma = 0: W(t) = W0 - Gamma q t."""
    gamma = 100.0
    step = stepper(SigmaModification(gamma, 0.0), DT, 1)
    a, c = coefficients(SigmaModification(gamma, 0.0), DT)
    assert a.item() == 1.0 and c.item() == pytest.approx(gamma * DT, rel=1e-14)
    W0, y_ad, phi_f = np.ones((1, 4)), np.array([[0.3]]), np.array([[1.0, -2.0, 0.5, 0.0]])
    W = torch.as_tensor(W0)
    for _ in range(250):
        W = step(W, torch.as_tensor(y_ad), torch.as_tensor(phi_f))
    np.testing.assert_allclose(W.numpy(), W0 - gamma * y_ad * phi_f * 250 * DT, rtol=1e-12)
