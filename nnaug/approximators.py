"""Approximators of the modelling error, eqs. (17), (19) and (59).

An approximator maps the features :math:`\\eta` to :math:`\\nu_{ad}` through adapted parameters
:math:`\\theta = [\\hat W, \\dots]` and gives, for each parameter, the regressor that the update law
trains it along. Adding one is a subclass plus a YAML file under ``configs/approximator/``.
"""


import copy
from typing import Annotated, Final

import torch

from nnaug.interfaces import Approximator
from nnaug.rules import FINITE, NONNEGATIVE, PER_MEMBER, POSITIVE, SEED, checked, choice, integer

__all__ = ["Approximator", "GaussianRBF", "SingleHiddenLayer", "output_layer", "MAX_NEURONS"]

#: most neurons of a built-in approximator (memory)
MAX_NEURONS = 10_000


def _generator(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(int(seed))


def output_layer(phi: torch.Tensor, W: torch.Tensor) -> torch.Tensor:
    r""":math:`\nu_{ad} = \hat W^T\phi` of each member (eq. 19), (B, 1) for ``phi`` and ``W`` (B, n_basis).

    One matrix product for a single member (2.65 µs against 3.97 µs for ``vecdot``: ``bench_overheads.py``).
    """
    if phi.shape[0] == 1:
        return torch.mm(phi, W.t())
    return torch.linalg.vecdot(phi, W).unsqueeze(1)


class GaussianRBF(Approximator):
    r"""Gaussian radial basis functions (59), :math:`\nu_{ad} = \hat W^T\phi`,
    :math:`\phi_k = \exp(-\|\eta-\eta_{c_k}\|^2 / 2\sigma_k)`.

    The distance is expanded as :math:`\|\eta\|^2 - 2\eta^T\eta_c + \|\eta_c\|^2`, so the basis is
    two matrix products and an exponential. The regressor of :math:`\hat W` is :math:`\phi`.

    Parameters
    ----------
    n_eta : int
        Length of the feature vector.
    n_centers : int
        Number of neurons (paper: 78).
    width : float
        :math:`\sigma_k`, the same for every neuron (paper: :math:`\sqrt 5`).
    grid_levels : int
        Number of levels on [-1, 1] per normalised coordinate.
    placement : {"random", "grid"}
        ``random``: each centre draws every coordinate at random from the levels (the paper);
        ``grid``: the centres are the first ``n_centers`` points of the full grid in a seeded
        random order, so no two coincide.
    seed : int
        Seed of the generator that places the centres.

    ``width`` and ``seed`` may differ between batch members. The bias coordinate of every centre is 1, so
    the constant input does not change distances.
    """

    batched: Final[bool]

    @checked
    def __init__(self, n_eta: int, n_centers: Annotated[int, integer(1, MAX_NEURONS)] = 78,
                 width: Annotated[float, POSITIVE, PER_MEMBER] = 5**0.5,
                 grid_levels: Annotated[int, integer(1, 1000)] = 5,
                 placement: Annotated[str, choice("random", "grid")] = "random",
                 seed: Annotated[int, SEED, PER_MEMBER] = 0):
        super().__init__()
        levels = torch.linspace(-1.0, 1.0, int(grid_levels), dtype=torch.float64)
        centers = levels[self._level_indices(placement, int(n_centers), n_eta, int(grid_levels), int(seed))]
        centers[:, 0] = 1.0
        self._set(centers.unsqueeze(0), torch.tensor([float(width)], dtype=torch.float64))
        self.width, self.seed = float(width), int(seed)

    def _set(self, centers: torch.Tensor, widths: torch.Tensor) -> None:
        """Buffers of the basis for centres (S, n_basis, n_eta) and widths (S,), S = 1 or one per member."""
        S = centers.shape[0]
        sigma = widths.reshape(S, 1, 1)
        self.n_basis, self.members = centers.shape[1], S
        self.batched = S > 1
        M = (centers / sigma).transpose(1, 2).contiguous()  # (S, n_eta, n_basis)
        b = -(centers**2).sum(2, keepdim=True).transpose(1, 2) / (2 * sigma)  # (S, 1, n_basis)
        A2 = (-1.0 / (2 * sigma)).expand(S, centers.shape[2], centers.shape[1]).contiguous()  # (S, n_eta, n_basis)
        self.register_buffer("centers", centers if self.batched else centers[0])
        self.register_buffer("M", M if self.batched else M[0])
        self.register_buffer("b", b if self.batched else b[0])  # (1, n_basis): no broadcast at B = 1
        self.register_buffer("A2", A2 if self.batched else A2[0])

    def basis_at(self, eta: torch.Tensor, width: torch.Tensor) -> torch.Tensor:
        r"""The basis :math:`\phi_k = \exp(-\|\eta-\eta_{c_k}\|^2 / 2\sigma)` (B, n_basis) for the width
        :math:`\sigma` given as a 0-d tensor, the same for every member, differentiable in it (while tuning it:
        :mod:`nnaug.tune`); the centres are the network's."""
        c = self.centers
        if self.batched:
            cross = torch.bmm(c, eta.unsqueeze(2)).squeeze(2)
        else:
            cross = eta @ c.t()
        d2 = (eta * eta).sum(1, keepdim=True) - 2.0 * cross + (c * c).sum(-1)
        return torch.exp(-d2 / (2.0 * width))

    @classmethod
    def stack(cls, members: list["GaussianRBF"]) -> "GaussianRBF":
        """One network acting as ``members`` (each with its own centres and width), in order."""
        out = copy.deepcopy(members[0])
        widths = torch.tensor([m.width for m in members], dtype=torch.float64)
        out._set(torch.stack([m.centers for m in members]), widths)
        out.width, out.seed = [m.width for m in members], [m.seed for m in members]
        return out

    @staticmethod
    def _level_indices(placement: str, n: int, n_eta: int, levels: int, seed: int) -> torch.Tensor:
        gen = _generator(seed)
        if placement == "random":
            return torch.randint(levels, (n, n_eta), generator=gen)
        free = n_eta - 1  # the bias coordinate is fixed
        if n > levels**free:
            raise ValueError(f"approximator.n_centers={n}: the grid has only {levels}**{free} points")
        picks: list[int] = []
        while len(picks) < n:  # distinct points of the grid, in a seeded random order
            for x in torch.randint(levels**free, (2 * n,), generator=gen).tolist():
                if x not in picks:
                    picks.append(x)
        picks = torch.tensor(picks[:n])
        digits = torch.stack([(picks // levels**i) % levels for i in range(free)], 1)
        return torch.cat([torch.zeros(n, 1, dtype=torch.long), digits], 1)

    def basis(self, eta: torch.Tensor) -> torch.Tensor:
        """The basis functions :math:`\\phi(\\eta)` (B, n_basis)."""
        if self.batched:
            e = eta.unsqueeze(1)
            return torch.baddbmm(self.b, e, self.M).baddbmm_(e * e, self.A2).squeeze(1).exp_()
        return torch.mm(eta, self.M).add_(self.b).addmm_(eta * eta, self.A2).exp_()

    def forward(self, eta: torch.Tensor, params: list[torch.Tensor]) -> tuple[torch.Tensor, list[torch.Tensor]]:
        phi = self.basis(eta)
        return output_layer(phi, params[0]), [phi]


class SingleHiddenLayer(Approximator):
    r"""Single-hidden-layer network :math:`\nu_{ad} = \hat W^T\sigma(\hat V^T\eta)` with both layers
    adapted (Hovakimyan, Nardi, Kim & Calise 2002, the paper's ref. 2).

    :math:`\sigma(z) = [b_w,\, \sigma(z_1), \dots, \sigma(z_{n_h})]` has a bias unit. The update laws
    use the Taylor-linearised regressors

    .. math::
        \rho_W = \hat\sigma - \hat\sigma'\hat V^T\eta, \qquad
        \rho_V = \eta\,(\hat W^T\hat\sigma'),

    where :math:`\hat\sigma'` is the Jacobian of :math:`\sigma` at :math:`\hat V^T\eta`.

    Parameters
    ----------
    n_eta : int
        Length of the feature vector.
    n_hidden : int
        Hidden neurons.
    activation : {"sigmoid", "tanh"}
        :math:`\sigma(z) = 1/(1+e^{-a z})` or :math:`\tanh(a z)`.
    slope : float
        Activation potential :math:`a`.
    bias_unit : float
        :math:`b_w`, the constant hidden output.
    init_scale : float
        :math:`\hat V(0)` is drawn uniformly from ``[-init_scale, init_scale]`` (zero makes every
        hidden neuron the same forever); :math:`\hat W(0) = 0`.
    seed : int
        Seed of :math:`\hat V(0)`; it may differ between batch members.
    """

    param_names = ("W", "V")

    @checked
    def __init__(self, n_eta: int, n_hidden: Annotated[int, integer(1, MAX_NEURONS)] = 10,
                 activation: Annotated[str, choice("sigmoid", "tanh")] = "sigmoid",
                 slope: Annotated[float, POSITIVE] = 1.0, bias_unit: Annotated[float, FINITE] = 1.0,
                 init_scale: Annotated[float, NONNEGATIVE] = 0.5, seed: Annotated[int, SEED, PER_MEMBER] = 0):
        super().__init__()
        self.tanh, self.slope, self.bias_unit = activation == "tanh", float(slope), float(bias_unit)
        self.n_hidden, self.n_basis = int(n_hidden), int(n_hidden) + 1
        self.seed = int(seed)
        V0 = (2 * torch.rand(n_eta, self.n_hidden, generator=_generator(seed), dtype=torch.float64) - 1) * init_scale
        self.register_buffer("V0", V0.unsqueeze(0))

    @classmethod
    def stack(cls, members: list["SingleHiddenLayer"]) -> "SingleHiddenLayer":
        """One network acting as ``members`` (each with its own :math:`\\hat V(0)`), in order."""
        out = copy.deepcopy(members[0])
        out.register_buffer("V0", torch.cat([m.V0 for m in members]))
        out.members, out.seed = len(members), [m.seed for m in members]
        return out

    def init_params(self, batch: int, dtype: torch.dtype, device) -> list[torch.Tensor]:
        W = torch.zeros(batch, self.n_basis, dtype=dtype, device=device)
        V = self.V0.to(dtype=dtype, device=device).expand(batch, -1, -1).clone()
        return [W, V]

    def forward(self, eta: torch.Tensor, params: list[torch.Tensor]) -> tuple[torch.Tensor, list[torch.Tensor]]:
        W, V = params[0], params[1]
        z = torch.bmm(eta.unsqueeze(1), V).squeeze(1)  # V^T eta, (B, n_hidden)
        if self.tanh:
            s = torch.tanh(self.slope * z)
            ds = self.slope * (1.0 - s * s)
        else:
            s = torch.sigmoid(self.slope * z)
            ds = self.slope * s * (1.0 - s)
        sigma = torch.cat([torch.full_like(z[:, :1], self.bias_unit), s], 1)
        rho_W = sigma - torch.cat([torch.zeros_like(z[:, :1]), ds * z], 1)
        rho_V = eta.unsqueeze(2) * (W[:, 1:] * ds).unsqueeze(1)
        return output_layer(sigma, W), [rho_W, rho_V]


