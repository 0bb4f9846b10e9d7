"""Weight update laws, eq. (31)."""


import torch
from torch import nn


class SigmaModification(nn.Module):
    r"""σ-modification (31), :math:`\dot{\hat W} = -\Gamma_W(\tilde y_{ad}\phi_f + \sigma\hat W)`.

    ``integrator="exact"`` samples the law exactly with :math:`\tilde y_{ad}\phi_f` held over the step,

    .. math::
        \hat W^+ = a\hat W - \frac{1-a}{\sigma}\,\tilde y_{ad}\phi_f, \qquad a = e^{-\Gamma_W\sigma\,dt}

    (:math:`\hat W^+ = \hat W - \Gamma_W dt\,\tilde y_{ad}\phi_f` when :math:`\sigma = 0`), which is
    stable for any gain, as the continuous law is. ``integrator="euler"`` is the forward-Euler step
    of a real-time implementation, :math:`a = 1 - \Gamma_W\sigma dt`, :math:`c = \Gamma_W dt`, which
    goes unstable once :math:`\Gamma_W\sigma dt > 2`.

    Parameters
    ----------
    gamma : float or sequence
        Adaptation gain :math:`\Gamma_W > 0`; one value per batch member if a sequence.
    sigma : float or sequence
        Leakage :math:`\sigma \ge 0`.
    integrator : {"exact", "euler"}
        How one sample of the law is taken.
    """

    def __init__(self, gamma=100.0, sigma=0.5, integrator: str = "exact"):
        super().__init__()
        if integrator not in ("exact", "euler"):
            raise ValueError(f"update_law.integrator={integrator!r}: allowed 'exact', 'euler'")
        self.integrator = integrator
        self.register_buffer("gamma", torch.as_tensor(gamma, dtype=torch.float64).reshape(-1, 1))
        self.register_buffer("sigma", torch.as_tensor(sigma, dtype=torch.float64).reshape(-1, 1))
        self.scalar, self.a, self.neg_c = True, 1.0, 0.0
        self.register_buffer("a_t", torch.ones(1, 1, dtype=torch.float64), persistent=False)
        self.register_buffer("neg_c_t", torch.zeros(1, 1, dtype=torch.float64), persistent=False)

    def coefficients(self, dt: float) -> tuple[torch.Tensor, torch.Tensor]:
        """``(a, c)`` of the sampled law, each (B or 1, 1)."""
        rate = self.gamma * self.sigma * dt
        if self.integrator == "euler":
            return 1.0 - rate, self.gamma * dt
        c = torch.where(self.sigma > 0, -torch.expm1(-rate) / self.sigma.clamp_min(1e-300), self.gamma * dt)
        return torch.exp(-rate), c

    def prepare(self, dt: float, batch: int) -> None:
        """Fix the sample time for the next run (``batch`` members)."""
        a, c = self.coefficients(dt)
        if a.shape[0] not in (1, batch):
            raise ValueError(f"update_law: {a.shape[0]} gains for a batch of {batch}")
        self.scalar = a.numel() == 1
        self.a, self.neg_c = float(a[0, 0]), -float(c[0, 0])
        self.a_t, self.neg_c_t = a, -c

    def step(self, W: torch.Tensor, y_ad: torch.Tensor, phi_f: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
        """One sample from ``W`` (B, n_basis) into ``out``; ``y_ad`` (B, 1)."""
        if self.scalar:
            return torch.mul(W, self.a, out=out).addcmul_(y_ad, phi_f, value=self.neg_c)
        return torch.mul(W, self.a_t, out=out).addcmul_(y_ad * self.neg_c_t, phi_f)
