"""Approximators of the modelling error, eqs. (17), (19) and (59).

An approximator maps the features :math:`\\eta` to :math:`\\nu_{ad}` through adapted parameters
:math:`\\theta = [\\hat W, \\dots]` and gives, for each parameter, the regressor that the update law
trains it along. Adding one is a subclass plus a YAML file under ``configs/approximator/``.
"""

import abc
from typing import Final

import torch
from torch import nn


def _centres_generator(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(int(seed))


def _seeds(seed) -> list[int]:
    return [int(seed)] if isinstance(seed, int) else [int(s) for s in seed]


def output_layer(phi: torch.Tensor, W: torch.Tensor) -> torch.Tensor:
    r""":math:`\nu_{ad} = \hat W^T\phi` of each member (eq. 19), (B, 1) for ``phi`` and ``W`` (B, n_basis).

    One matrix product for a single member (2.65 µs against 3.97 µs for ``vecdot``: ``bench_overheads.py``).
    """
    if phi.shape[0] == 1:
        return torch.mm(phi, W.t())
    return torch.linalg.vecdot(phi, W).unsqueeze(1)


class Approximator(nn.Module, abc.ABC):
    r"""The adaptive element :math:`\nu_{ad} = f(\eta;\,\theta)` (eq. 19).

    The parameters :math:`\theta` are state, owned by the loop, changed only by an update law
    (they are not ``nn.Parameter``). The first is always the output-layer weights :math:`\hat W`
    (B, n_basis), whose norm the loop records; ``param_names`` names them, one per parameter, for
    their histograms (``weights/<name>`` in TensorBoard).

    Subclasses set ``n_basis`` and implement :meth:`forward`; ``members`` is the number of batch
    members with their own fixed structure (e.g. centres), 1 if all share it. To run at full speed
    ``forward`` must compile with TorchScript (type annotations, no Python containers other than
    lists); otherwise the loop runs it as plain Python.
    """

    n_basis: int
    members: int = 1
    param_names: tuple[str, ...] = ("W",)

    def init_params(self, batch: int, dtype: torch.dtype, device) -> list[torch.Tensor]:
        """Initial parameters, each with a leading batch dimension; zero weights by default."""
        return [torch.zeros(batch, self.n_basis, dtype=dtype, device=device)]

    @abc.abstractmethod
    def forward(self, eta: torch.Tensor, params: list[torch.Tensor]) -> tuple[torch.Tensor, list[torch.Tensor]]:
        r"""``(nu_ad, regressors)`` for features ``eta`` (B, n_eta).

        ``nu_ad`` is (B, 1), a column like every loop signal (:func:`output_layer` gives
        :math:`\hat W^T\phi`); ``regressors[i]`` has the shape of ``params[i]`` and is the direction
        :math:`\partial\nu_{ad}/\partial\theta_i` (linearised where the approximator is not linear
        in its parameters) that the update law filters through :math:`T^{-1}(s)` and trains along.
        """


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
    width : float or sequence of float
        :math:`\sigma_k`, the same for every neuron (paper: :math:`\sqrt 5`); one per batch
        member if a sequence.
    grid_levels : int
        Number of levels on [-1, 1] per normalised coordinate.
    placement : {"random", "grid"}
        ``random``: each centre draws every coordinate at random from the levels (the paper);
        ``grid``: the centres are the first ``n_centers`` points of the full grid in a seeded
        random order, so no two coincide.
    seed : int or sequence of int
        Seed of the generator that places the centres; one seed per batch member gives each
        member its own centres.

    The bias coordinate of every centre is 1, so the constant input does not change distances.
    """

    batched: Final[bool]

    def __init__(self, n_eta: int, n_centers: int = 78, width: float = 5**0.5, grid_levels: int = 5,
                 placement: str = "random", seed=0):
        super().__init__()
        if placement not in ("random", "grid"):
            raise ValueError(f"approximator.placement={placement!r}: allowed 'random', 'grid'")
        seeds = _seeds(seed)
        widths = [float(width)] if isinstance(width, (int, float)) else [float(w) for w in width]
        S = max(len(seeds), len(widths))
        if {len(seeds), len(widths)} - {1, S}:
            raise ValueError(f"approximator: {len(seeds)} seeds and {len(widths)} widths do not match")
        levels = torch.linspace(-1.0, 1.0, int(grid_levels), dtype=torch.float64)
        centers = torch.stack([levels[self._level_indices(placement, int(n_centers), n_eta, int(grid_levels), s)]
                               for s in seeds]).expand(S, -1, -1).clone()
        centers[:, :, 0] = 1.0
        sigma = torch.tensor(widths, dtype=torch.float64).expand(S).reshape(S, 1, 1)  # (S, 1, 1)
        self.n_basis, self.members = int(n_centers), S
        self.batched = S > 1
        M = (centers / sigma).transpose(1, 2).contiguous()  # (S, n_eta, n_basis)
        b = -(centers**2).sum(2, keepdim=True).transpose(1, 2) / (2 * sigma)  # (S, 1, n_basis)
        A2 = (-1.0 / (2 * sigma)).expand(S, n_eta, int(n_centers)).contiguous()  # (S, n_eta, n_basis)
        self.register_buffer("centers", centers if self.batched else centers[0])
        self.register_buffer("M", M if self.batched else M[0])
        self.register_buffer("b", b if self.batched else b[0])  # (1, n_basis): no broadcast at B = 1
        self.register_buffer("A2", A2 if self.batched else A2[0])

    @staticmethod
    def _level_indices(placement: str, n: int, n_eta: int, levels: int, seed: int) -> torch.Tensor:
        gen = _centres_generator(seed)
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
    seed : int or sequence of int
        Seed of :math:`\hat V(0)`, one per batch member if a sequence.
    """

    param_names = ("W", "V")

    def __init__(self, n_eta: int, n_hidden: int = 10, activation: str = "sigmoid", slope: float = 1.0,
                 bias_unit: float = 1.0, init_scale: float = 0.5, seed=0):
        super().__init__()
        if activation not in ("sigmoid", "tanh"):
            raise ValueError(f"approximator.activation={activation!r}: allowed 'sigmoid', 'tanh'")
        self.tanh, self.slope, self.bias_unit = activation == "tanh", float(slope), float(bias_unit)
        self.n_hidden, self.n_basis = int(n_hidden), int(n_hidden) + 1
        seeds = _seeds(seed)
        self.members = len(seeds)
        V0 = [(2 * torch.rand(n_eta, self.n_hidden, generator=_centres_generator(s), dtype=torch.float64) - 1)
              * float(init_scale) for s in seeds]
        self.register_buffer("V0", torch.stack(V0))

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


