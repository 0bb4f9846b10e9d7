"""Weight update laws, eq. (31)."""

from __future__ import annotations

import torch
from torch import nn


class SigmaModification(nn.Module):
    r"""σ-modification (31), :math:`\dot{\hat W} = -\Gamma_W(\tilde y_{ad}\phi_f + \sigma\hat W)`.

    Sampled exactly with :math:`\tilde y_{ad}\phi_f` held over the step:

    .. math::
        \hat W^+ = a\hat W - \frac{1-a}{\sigma}\,\tilde y_{ad}\phi_f, \qquad a = e^{-\Gamma_W\sigma\,dt}

    (:math:`\hat W^+ = \hat W - \Gamma_W dt\,\tilde y_{ad}\phi_f` when :math:`\sigma = 0`).

    Parameters
    ----------
    gamma : float or sequence
        Adaptation gain :math:`\Gamma_W > 0`; one value per batch member if a sequence.
    sigma : float or sequence
        Leakage :math:`\sigma \ge 0`.
    """

    def __init__(self, gamma=100.0, sigma=0.5):
        super().__init__()
        self.register_buffer("gamma", torch.as_tensor(gamma, dtype=torch.float64).reshape(-1, 1))
        self.register_buffer("sigma", torch.as_tensor(sigma, dtype=torch.float64).reshape(-1, 1))

    def coefficients(self, dt: float, dtype, device):
        """``(a, -c)`` of the sampled law: floats for scalar gains, else (B, 1) tensors."""
        rate = self.gamma * self.sigma * dt
        a = torch.exp(-rate)
        c = torch.where(self.sigma > 0, -torch.expm1(-rate) / self.sigma.clamp_min(1e-300), self.gamma * dt)
        if a.numel() == 1 and c.numel() == 1:
            return float(a), -float(c)
        return a.to(dtype=dtype, device=device), (-c).to(dtype=dtype, device=device)

    @staticmethod
    def step(W: torch.Tensor, y_ad: torch.Tensor, phi_f: torch.Tensor, a, neg_c, out: torch.Tensor) -> torch.Tensor:
        """One sample of the law from ``W`` (B, n_basis) into ``out``; ``y_ad`` (B, 1).

        ``a`` and ``neg_c`` are floats for scalar gains, (B, 1) tensors for per-member gains.
        """
        if isinstance(neg_c, float):
            return torch.mul(W, a, out=out).addcmul_(y_ad, phi_f, value=neg_c)
        return torch.mul(W, a, out=out).addcmul_(y_ad * neg_c, phi_f)
