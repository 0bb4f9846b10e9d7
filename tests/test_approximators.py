"""Gaussian RBF network (59): the basis against the direct formula, and the centres' construction."""

import numpy as np
import pytest
import torch

from nnaug.approximators import GaussianRBF


def naive_basis(eta, centers, width):
    """phi_k = exp(-||eta - c_k||^2 / (2 sigma)), one neuron and one member at a time."""
    B, n = eta.shape[0], centers.shape[0]
    phi = np.empty((B, n))
    for b in range(B):
        for k in range(n):
            d2 = sum((eta[b, i] - centers[k, i]) ** 2 for i in range(eta.shape[1]))
            phi[b, k] = np.exp(-d2 / (2 * width))
    return phi


@pytest.mark.parametrize("n_eta, n_centers, width", [(12, 78, 5**0.5), (4, 9, 0.3), (7, 1, 2.0)])
def test_basis_equals_direct_formula(n_eta, n_centers, width):
    rbf = GaussianRBF(n_eta, n_centers=n_centers, width=width, seed=3)
    rng = np.random.default_rng(0)
    eta = rng.uniform(-1.5, 1.5, size=(5, n_eta))
    eta[:, 0] = 1.0  # the bias entry
    eta[-1] = rbf.centers[0].numpy()  # exactly on a centre: phi = 1
    phi = rbf.basis(torch.as_tensor(eta)).numpy()
    ref = naive_basis(eta, rbf.centers.numpy(), width)
    assert phi.shape == (5, n_centers)
    np.testing.assert_allclose(phi, ref, rtol=1e-12, atol=1e-15)
    assert phi[-1, 0] == pytest.approx(1.0, abs=1e-14)


def test_forward_is_weighted_sum():
    rbf = GaussianRBF(12, seed=1)
    rng = np.random.default_rng(2)
    eta, W = rng.normal(size=(3, 12)), rng.normal(size=(3, 78))
    nu, phi = rbf(torch.as_tensor(eta), torch.as_tensor(W))
    ref_phi = naive_basis(eta, rbf.centers.numpy(), 5**0.5)
    np.testing.assert_allclose(phi.numpy(), ref_phi, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(nu).reshape(3), (W * ref_phi).sum(1), rtol=1e-12)


def test_float32_basis():
    rbf = GaussianRBF(12, seed=0).to(torch.float32)
    rng = np.random.default_rng(4)
    eta = rng.uniform(-1, 1, size=(4, 12)).astype(np.float32)
    phi = rbf.basis(torch.as_tensor(eta))
    assert phi.dtype == torch.float32
    np.testing.assert_allclose(phi.numpy(), naive_basis(eta.astype(float), rbf.centers.double().numpy(), 5**0.5),
                               rtol=2e-5, atol=1e-7)


def test_centres_on_grid_and_seeded():
    a, b, c = GaussianRBF(12, seed=0), GaussianRBF(12, seed=0), GaussianRBF(12, seed=1)
    assert a.centers.shape == (78, 12) and a.n_basis == 78
    assert torch.equal(a.centers, b.centers)
    assert not torch.equal(a.centers, c.centers)
    assert torch.all(a.centers[:, 0] == 1.0)  # bias coordinate
    levels = np.linspace(-1, 1, 5)
    dist = np.abs(a.centers[:, 1:].numpy()[..., None] - levels).min(-1)
    assert dist.max() < 1e-15
    # 78 x 11 draws from 5 levels: every level is used
    assert {float(x) for x in np.round(a.centers[:, 1:].numpy().ravel(), 12)} == set(np.round(levels, 12))
