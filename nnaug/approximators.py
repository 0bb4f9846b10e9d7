"""Approximators of the modelling error, eqs. (17), (19) and (59)."""


import abc

import torch
from torch import nn


class Approximator(nn.Module, abc.ABC):
    r"""A linearly parameterised approximator :math:`\nu_{ad} = \hat W^T \phi(\eta)` (eq. 19).

    Subclasses fix the basis :math:`\phi`; the adapted weights :math:`\hat W` (B, n_basis) are
    state, owned by the loop and changed only by an update law.
    """

    n_basis: int

    @abc.abstractmethod
    def basis(self, eta: torch.Tensor) -> torch.Tensor:
        """Basis functions ``phi`` (B, n_basis) of the features ``eta`` (B, n_eta)."""

    def forward(self, eta: torch.Tensor, W: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(nu_ad, phi)``, ``nu_ad`` (B,)."""
        phi = self.basis(eta)
        return torch.linalg.vecdot(phi, W), phi


class GaussianRBF(Approximator):
    r"""Gaussian radial basis functions (59), :math:`\phi_k = \exp(-\|\eta-\eta_{c_k}\|^2 / 2\sigma_k)`.

    The distance is expanded as :math:`\|\eta\|^2 - 2\eta^T\eta_c + \|\eta_c\|^2`, so the basis is
    two matrix products and an exponential.

    Parameters
    ----------
    n_eta : int
        Length of the feature vector.
    n_centers : int
        Number of neurons (paper: 78).
    width : float
        :math:`\sigma_k`, the same for every neuron (paper: :math:`\sqrt 5`).
    grid_levels : int
        Centres are drawn at random from a grid of this many levels on [-1, 1] in each
        normalised coordinate (the bias coordinate of every centre is 1).
    seed : int or sequence of int
        Seed of the generator that draws the centres; one seed per batch member gives each
        member its own centres.
    """

    def __init__(self, n_eta: int, n_centers: int = 78, width: float = 5**0.5, grid_levels: int = 5, seed=0):
        super().__init__()
        seeds = [int(seed)] if isinstance(seed, int) else [int(s) for s in seed]
        levels = torch.linspace(-1.0, 1.0, int(grid_levels), dtype=torch.float64)
        centers = torch.stack([levels[torch.randint(int(grid_levels), (int(n_centers), n_eta),
                                                    generator=torch.Generator().manual_seed(s))] for s in seeds])
        centers[:, :, 0] = 1.0
        sigma = torch.full((int(n_centers),), float(width), dtype=torch.float64)
        self.n_basis, self.members = int(n_centers), len(seeds)
        self.batched = self.members > 1
        M = (centers / sigma[:, None]).transpose(1, 2).contiguous()  # (S, n_eta, n_basis)
        b = -(centers**2).sum(2) / (2 * sigma)  # (S, n_basis)
        self.register_buffer("centers", centers if self.batched else centers[0])
        self.register_buffer("M", M if self.batched else M[0])
        self.register_buffer("b", b.unsqueeze(1) if self.batched else b[0])
        self.register_buffer("A2", (-1.0 / (2 * sigma)).expand(n_eta, -1).contiguous())

    def basis(self, eta: torch.Tensor) -> torch.Tensor:
        if self.batched:
            arg = torch.baddbmm(self.b, eta.unsqueeze(1), self.M).squeeze(1)
        else:
            arg = torch.addmm(self.b, eta, self.M)
        return arg.addmm_(eta * eta, self.A2).exp_()
