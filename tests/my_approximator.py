"""Approximators defined outside nnaug, as a user writes them: each one class, linear in its weights.

``CosineFeatures`` compiles with TorchScript (the loop runs it at full speed); ``QuadraticFeatures``
indexes with numpy arrays in ``forward``, which TorchScript cannot compile, so the loop runs it as
plain Python (with a warning). The loop hands both the features ``eta`` (B, n_eta); the app passes
``n_eta`` to the constructor (``instantiate(cfg.approximator, n_eta=features.n_eta(dt))``).

Selected with ``tests/`` on PYTHONPATH, either from the command line::

    nnaug '~approximator' +approximator._target_=my_approximator.CosineFeatures +approximator.n_features=24

or through the YAML file ``tests/configs/approximator/cosine.yaml``:
``nnaug --config-dir tests/configs approximator=cosine``.
"""

import math

import numpy as np
import torch

from nnaug.approximators import Approximator, output_layer


class CosineFeatures(Approximator):
    r"""Random cosine features, :math:`\nu_{ad} = \hat W^T\phi`, :math:`\phi_k = \cos(\omega_k^T\eta + b_k)`.

    Parameters
    ----------
    n_eta : int
        Length of the feature vector (given by the app).
    n_features : int
        Number of features.
    bandwidth : float
        :math:`\omega_k \sim N(0, I/\mathrm{bandwidth}^2)`; :math:`b_k \sim U[0, 2\pi)`.
    seed : int
        Seed of :math:`\omega` and :math:`b`.
    """

    def __init__(self, n_eta: int, n_features: int = 32, bandwidth: float = 2.0, seed: int = 0):
        super().__init__()
        gen = torch.Generator().manual_seed(int(seed))
        self.n_basis = int(n_features)
        self.register_buffer("omega", torch.randn(n_eta, self.n_basis, generator=gen, dtype=torch.float64) / bandwidth)
        self.register_buffer("b", 2 * math.pi * torch.rand(self.n_basis, generator=gen, dtype=torch.float64))

    def forward(self, eta: torch.Tensor, params: list[torch.Tensor]) -> tuple[torch.Tensor, list[torch.Tensor]]:
        phi = torch.cos(eta @ self.omega + self.b)
        return output_layer(phi, params[0]), [phi]


class QuadraticFeatures(Approximator):
    r"""All products of two features, :math:`\phi = [\eta_i\eta_j]_{i \le j}` times ``scale``
    (:math:`\eta_0 = 1` makes it a full quadratic), :math:`\nu_{ad} = \hat W^T\phi`.

    The index pairs are numpy arrays, which TorchScript cannot compile: the loop runs this class as
    plain Python."""

    def __init__(self, n_eta: int, scale: float = 1.0):
        super().__init__()
        self.scale = float(scale)
        self.i, self.j = np.triu_indices(int(n_eta))
        self.n_basis = len(self.i)

    def forward(self, eta, params):
        phi = self.scale * eta[:, self.i] * eta[:, self.j]
        return (phi * params[0]).sum(1, keepdim=True), [phi]
