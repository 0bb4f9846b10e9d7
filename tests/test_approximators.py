"""Approximators: the Gaussian RBF network (59) and the single-hidden-layer network, against direct
formulas, derivatives, and the construction of their fixed parts."""

import numpy as np
import pytest
import torch

from nnaug.approximators import GaussianRBF, SingleHiddenLayer

from helpers import rounding

#: float64's rounding unit, which the tolerances of computed values here are scaled from
EPS = np.finfo(np.float64).eps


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
    np.testing.assert_allclose(phi, ref, rtol=1e-12, atol=rounding(ref))
    # on a centre the exponent is a difference of terms of size |eta|^2 / (2 width): its rounding, not exactly 0
    assert phi[-1, 0] == pytest.approx(1.0, abs=16 * EPS * (1 + eta[-1] @ eta[-1]) / (2 * width))


@pytest.mark.parametrize("B", [1, 3])  # output_layer: one product for a single member, vecdot for several
def test_forward_is_weighted_sum(B):
    rbf = GaussianRBF(12, seed=1)
    rng = np.random.default_rng(2)
    eta, W = rng.normal(size=(B, 12)), rng.normal(size=(B, 78))
    nu, regressors = rbf(torch.as_tensor(eta), [torch.as_tensor(W)])
    assert len(regressors) == 1 and nu.shape == (B, 1)
    phi = regressors[0]
    ref_phi = naive_basis(eta, rbf.centers.numpy(), 5**0.5)
    np.testing.assert_allclose(phi.numpy(), ref_phi, rtol=1e-12)
    np.testing.assert_allclose(nu.numpy()[:, 0], (W * ref_phi).sum(1), rtol=1e-12)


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
    assert dist.max() <= 4 * EPS  # torch's and numpy's linspace on [-1, 1] may round differently
    # 78 x 11 draws from 5 levels: every level is used
    assert {float(x) for x in np.round(a.centers[:, 1:].numpy().ravel(), 12)} == set(np.round(levels, 12))


def test_grid_placement_gives_distinct_grid_points():
    """placement=grid: no two centres coincide, every coordinate is a grid level, bias 1; seeded."""
    levels = np.linspace(-1, 1, 3)
    a = GaussianRBF(4, n_centers=20, grid_levels=3, placement="grid", seed=5)
    b = GaussianRBF(4, n_centers=20, grid_levels=3, placement="grid", seed=5)
    c = GaussianRBF(4, n_centers=20, grid_levels=3, placement="grid", seed=6)
    C = a.centers.numpy()
    assert C.shape == (20, 4) and a.n_basis == 20
    np.testing.assert_array_equal(C[:, 0], 1.0)
    assert np.abs(C[:, 1:, None] - levels).min(-1).max() <= 4 * EPS  # levels of size 1, up to their rounding
    assert len({tuple(row) for row in C.tolist()}) == 20  # distinct
    assert torch.equal(a.centers, b.centers) and not torch.equal(a.centers, c.centers)
    # the whole grid: 3**3 points, each exactly once
    full = GaussianRBF(4, n_centers=27, grid_levels=3, placement="grid", seed=1).centers.numpy()
    expected = {(1.0, x, y, z) for x in levels for y in levels for z in levels}
    assert {tuple(row) for row in full.tolist()} == expected and len(full) == 27
    # the paper's 12 inputs, 5 levels: 78 distinct points of the 5**11 grid
    paper = GaussianRBF(12, placement="grid", seed=0).centers.numpy()
    assert len({tuple(row) for row in paper.tolist()}) == 78
    assert np.abs(paper[:, 1:, None] - np.linspace(-1, 1, 5)).min(-1).max() <= 4 * EPS
    with pytest.raises(ValueError):
        GaussianRBF(4, n_centers=28, grid_levels=3, placement="grid")  # more centres than grid points
    with pytest.raises(ValueError):
        GaussianRBF(4, placement="hexagonal")


def test_random_placement_can_repeat_but_grid_cannot():
    """With 27 centres on a 27-point grid, random draws (the paper's placement) repeat points."""
    rand = GaussianRBF(4, n_centers=27, grid_levels=3, placement="random", seed=1).centers.numpy()
    assert len({tuple(row) for row in rand.tolist()}) < 27


# ----------------------------------------------------------------------------------------------
# single hidden layer (Hovakimyan, Nardi, Kim & Calise 2002)


def naive_shl(eta, W, V, activation, slope, bias_unit):
    """nu = W^T sigma(V^T eta) with the bias unit, and the Taylor-linearised regressors
    rho_W = sigma - sigma' V^T eta, rho_V = eta (W^T sigma'), one member and one neuron at a time."""
    B, n_eta = eta.shape
    n_h = V.shape[2]
    nu, rho_W, rho_V = np.empty(B), np.empty((B, n_h + 1)), np.empty((B, n_eta, n_h))
    for b in range(B):
        z = [sum(V[b, i, j] * eta[b, i] for i in range(n_eta)) for j in range(n_h)]
        if activation == "sigmoid":
            s = [1.0 / (1.0 + np.exp(-slope * zj)) for zj in z]
            ds = [slope * sj * (1.0 - sj) for sj in s]
        else:
            s = [np.tanh(slope * zj) for zj in z]
            ds = [slope * (1.0 - sj * sj) for sj in s]
        sigma = [bias_unit] + s
        nu[b] = sum(W[b, k] * sigma[k] for k in range(n_h + 1))
        rho_W[b] = [bias_unit] + [s[j] - ds[j] * z[j] for j in range(n_h)]
        for i in range(n_eta):
            for j in range(n_h):
                rho_V[b, i, j] = eta[b, i] * W[b, 1 + j] * ds[j]
    return nu, rho_W, rho_V


def shl_case(activation, seed=0, B=4, n_eta=7, n_hidden=5, slope=1.7, bias_unit=0.8):
    shl = SingleHiddenLayer(n_eta, n_hidden=n_hidden, activation=activation, slope=slope, bias_unit=bias_unit,
                            init_scale=0.9, seed=seed)
    rng = np.random.default_rng(seed + 10)
    eta = rng.uniform(-1.5, 1.5, size=(B, n_eta))
    eta[:, 0] = 1.0
    W, V = rng.normal(size=(B, n_hidden + 1)), rng.normal(size=(B, n_eta, n_hidden))
    return shl, eta, W, V


@pytest.mark.parametrize("activation", ["sigmoid", "tanh"])
def test_shl_forward_and_regressors_equal_direct_formula(activation):
    shl, eta, W, V = shl_case(activation)
    nu, regs = shl(torch.as_tensor(eta), [torch.as_tensor(W), torch.as_tensor(V)])
    ref_nu, ref_W, ref_V = naive_shl(eta, W, V, activation, 1.7, 0.8)
    assert nu.shape == (4, 1) and len(regs) == 2
    assert regs[0].shape == W.shape and regs[1].shape == V.shape
    np.testing.assert_allclose(nu.numpy()[:, 0], ref_nu, rtol=1e-12, atol=rounding(ref_nu))
    np.testing.assert_allclose(regs[0].numpy(), ref_W, rtol=1e-12, atol=rounding(ref_W))
    np.testing.assert_allclose(regs[1].numpy(), ref_V, rtol=1e-12, atol=rounding(ref_V))
    assert shl.n_basis == 6


@pytest.mark.parametrize("activation", ["sigmoid", "tanh"])
def test_shl_regressors_are_the_derivatives_of_nu(activation):
    """rho_V = d nu / dV exactly, and rho_W + [0, sigma' V^T eta] = sigma = d nu / dW: by autograd and by
    central finite differences."""
    shl, eta, W, V = shl_case(activation, seed=3)
    eta_t = torch.as_tensor(eta)
    Wt, Vt = torch.as_tensor(W).requires_grad_(), torch.as_tensor(V).requires_grad_()
    nu, regs = shl(eta_t, [Wt, Vt])
    dW, dV = torch.autograd.grad(nu.sum(), [Wt, Vt])  # members are independent: the sum separates them
    np.testing.assert_allclose(regs[1].detach().numpy(), dV.numpy(), rtol=1e-12, atol=rounding(dV.numpy()))
    z = np.einsum("bi,bij->bj", eta, V)
    s = 1 / (1 + np.exp(-1.7 * z)) if activation == "sigmoid" else np.tanh(1.7 * z)
    ds = 1.7 * s * (1 - s) if activation == "sigmoid" else 1.7 * (1 - s * s)
    correction = np.concatenate([np.zeros((4, 1)), ds * z], 1)
    np.testing.assert_allclose(regs[0].detach().numpy() + correction, dW.numpy(), rtol=1e-12,
                               atol=rounding(dW.numpy()))

    def nu_of(Wn, Vn):
        return shl(eta_t, [torch.as_tensor(Wn), torch.as_tensor(Vn)])[0].numpy()[:, 0]

    h = 1e-6
    fd_V = np.empty_like(V)
    for i in range(V.shape[1]):
        for j in range(V.shape[2]):
            dVij = np.zeros_like(V)
            dVij[:, i, j] = h
            fd_V[:, i, j] = (nu_of(W, V + dVij) - nu_of(W, V - dVij)) / (2 * h)
    np.testing.assert_allclose(regs[1].detach().numpy(), fd_V, rtol=1e-7, atol=1e-8)
    fd_W = np.stack([(nu_of(W + h * e, V) - nu_of(W - h * e, V)) / (2 * h) for e in np.eye(W.shape[1])], 1)
    np.testing.assert_allclose(regs[0].detach().numpy() + correction, fd_W, rtol=1e-7, atol=1e-8)


def test_shl_initial_parameters():
    """W(0) = 0; V(0) uniform on [-init_scale, init_scale], seeded; one seed per member gives each member
    its own V(0), equal to that seed's single-member V(0)."""
    seeds = [0, 1, 2]
    shl = SingleHiddenLayer.stack([SingleHiddenLayer(12, n_hidden=10, init_scale=0.3, seed=s) for s in seeds])
    assert shl.members == 3
    W, V = shl.init_params(3, torch.float64, "cpu")
    assert W.shape == (3, 11) and V.shape == (3, 12, 10)
    np.testing.assert_array_equal(W.numpy(), 0.0)
    assert V.abs().max() <= 0.3 and V.abs().max() > 0.25
    for b, s in enumerate(seeds):
        single = SingleHiddenLayer(12, n_hidden=10, init_scale=0.3, seed=s)
        assert single.members == 1
        _, V1 = single.init_params(2, torch.float64, "cpu")  # one seed, shared by every member
        assert torch.equal(V1[0], V1[1]) and torch.equal(V[b], V1[0])
    assert not torch.equal(V[0], V[1]) and not torch.equal(V[1], V[2])
    # the parameters are fresh tensors: updating one member in place leaves V(0) and the others alone
    V[0].zero_()
    assert shl.V0[0].abs().max() > 0 and V[1].abs().max() > 0
    V32 = shl.init_params(3, torch.float32, "cpu")[1]
    assert V32.dtype == torch.float32
    with pytest.raises(ValueError):
        SingleHiddenLayer(12, activation="relu")
