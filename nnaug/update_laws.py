"""Update laws of the adapted parameters, eq. (31) and its robust variants.

Each law moves every parameter :math:`\\theta_i` of the approximator along its filtered regressor
:math:`\\rho_{f,i}` (the training term :math:`\\tilde y_{ad}\\rho_{f,i}`, eq. 31), with its own gain
:math:`\\Gamma_i`: ``gamma`` for the output weights :math:`\\hat W`, ``gamma_v`` for the others
(the hidden layer :math:`\\hat V` of ``shl``). Gains may be one value or one per batch member.
"""

import abc
from typing import Final

import torch
from torch import nn

INTEGRATORS = ("exact", "euler")


def _column(x, name: str) -> torch.Tensor:
    value = torch.as_tensor(x, dtype=torch.float64).reshape(-1, 1)
    if (value < 0).any():
        raise ValueError(f"update_law.{name}={x}: must be >= 0")
    return value


def _like(c: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """A (B or 1, 1) coefficient shaped to broadcast against parameter ``p``."""
    return c.reshape([c.shape[0]] + [1] * (p.dim() - 1))


class UpdateLaw(nn.Module, abc.ABC):
    """A law :math:`\\dot\\theta_i = -\\Gamma_i(\\tilde y_{ad}\\rho_{f,i} + \\dots)` sampled once a step.

    :meth:`prepare` fixes the sample time before a run; :meth:`step` writes the new first
    parameter into ``out`` and updates the others in place.
    """

    def __init__(self, gamma=100.0, gamma_v=None, integrator: str = "exact"):
        super().__init__()
        if integrator not in INTEGRATORS:
            raise ValueError(f"update_law.integrator={integrator!r}: allowed {INTEGRATORS}")
        self.integrator = integrator
        self.register_buffer("gamma", _column(gamma, "gamma"))
        self.register_buffer("gamma_v", _column(gamma if gamma_v is None else gamma_v, "gamma_v"))
        self.dt = 0.0

    def gains(self, i: int) -> torch.Tensor:
        """:math:`\\Gamma_i`, (B or 1, 1)."""
        return self.gamma if i == 0 else self.gamma_v

    def prepare(self, dt: float, batch: int) -> None:
        """Fix the sample time for the next run of ``batch`` members."""
        for g in (self.gamma, self.gamma_v, *self.extra_gains()):
            if g.shape[0] not in (1, batch):
                raise ValueError(f"update_law: {g.shape[0]} gains for a batch of {batch}")
        self.dt = float(dt)

    def extra_gains(self) -> list[torch.Tensor]:
        return []

    @abc.abstractmethod
    def step(self, params: list[torch.Tensor], y_ad: torch.Tensor, reg_f: list[torch.Tensor],
             out: torch.Tensor) -> list[torch.Tensor]:
        """One sample: ``y_ad`` (B, 1), ``reg_f[i]`` shaped like ``params[i]``; returns the new parameters."""


class SigmaModification(UpdateLaw):
    r"""σ-modification (31), :math:`\dot\theta = -\Gamma(\tilde y_{ad}\rho_f + \sigma\theta)`.

    ``integrator="exact"`` samples the law exactly with :math:`\tilde y_{ad}\rho_f` held over the step,

    .. math::
        \theta^+ = a\theta - \frac{1-a}{\sigma}\,\tilde y_{ad}\rho_f, \qquad a = e^{-\Gamma\sigma\,dt}

    (:math:`\theta^+ = \theta - \Gamma dt\,\tilde y_{ad}\rho_f` when :math:`\sigma = 0`), which is
    stable for any gain, as the continuous law is. ``integrator="euler"`` is the forward-Euler step
    of a real-time implementation, :math:`a = 1 - \Gamma\sigma dt`, :math:`c = \Gamma dt`, which goes
    unstable once :math:`\Gamma\sigma dt > 2`.

    Parameters
    ----------
    gamma, gamma_v : float or sequence
        Adaptation gains :math:`\Gamma_W, \Gamma_V \ge 0`; ``gamma_v`` defaults to ``gamma``.
    sigma : float or sequence
        Leakage :math:`\sigma \ge 0`.
    integrator : {"exact", "euler"}
        How one sample of the law is taken.
    """

    #: one member with scalar gains (set by :meth:`prepare`): the update of W is then one product
    single: Final[bool]

    def __init__(self, gamma=100.0, sigma=0.5, gamma_v=None, integrator: str = "exact"):
        super().__init__(gamma, gamma_v, integrator)
        self.register_buffer("sigma", _column(sigma, "sigma"))
        self.scalar, self.single = True, False
        self.a: list[float] = []
        self.neg_c: list[float] = []
        self.a_t: list[torch.Tensor] = []
        self.neg_c_t: list[torch.Tensor] = []

    def extra_gains(self) -> list[torch.Tensor]:
        return [self.sigma]

    def coefficients(self, dt: float, i: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
        """``(a, c)`` of the sampled law for parameter ``i``, each (B or 1, 1)."""
        gamma = self.gains(i)
        rate = gamma * self.sigma * dt
        if self.integrator == "euler":
            return 1.0 - rate, (gamma * dt).expand_as(rate)
        c = torch.where(self.sigma > 0, -torch.expm1(-rate) / self.sigma.clamp_min(1e-300), gamma * dt)
        return torch.exp(-rate), c

    def prepare(self, dt: float, batch: int) -> None:
        super().prepare(dt, batch)
        coef = [self.coefficients(dt, i) for i in (0, 1)]
        self.scalar = all(a.numel() == 1 and c.numel() == 1 for a, c in coef)
        self.single = self.scalar and batch == 1
        self.a, self.neg_c = [float(a[0, 0]) for a, _ in coef], [-float(c[0, 0]) for _, c in coef]
        self.a_t, self.neg_c_t = [a for a, _ in coef], [-c for _, c in coef]

    def step(self, params: list[torch.Tensor], y_ad: torch.Tensor, reg_f: list[torch.Tensor],
             out: torch.Tensor) -> list[torch.Tensor]:
        if self.single:  # a W + (-c) y_ad rho_f as one (1, 1) @ (1, n) product
            new = [torch.addmm(params[0], y_ad, reg_f[0], beta=self.a[0], alpha=self.neg_c[0], out=out)]
        else:
            new = [self.update(params[0], y_ad, reg_f[0], 0, out)]
        for i in range(1, len(params)):
            new.append(self.update(params[i], y_ad, reg_f[i], 1, params[i]))
        return new

    def update(self, p: torch.Tensor, y_ad: torch.Tensor, r: torch.Tensor, j: int,
               target: torch.Tensor) -> torch.Tensor:
        r""":math:`a\theta - c\,\tilde y_{ad}\rho_f` of parameter ``p`` with the gains of kind ``j`` (0: W,
        1: the others), written to ``target``."""
        y = y_ad if p.dim() == 2 else y_ad.view([y_ad.shape[0]] + [1] * (p.dim() - 1))
        if self.scalar:
            return torch.mul(p, self.a[j], out=target).addcmul_(y, r, value=self.neg_c[j])
        a, nc = _like(self.a_t[j], p), _like(self.neg_c_t[j], p)
        return torch.mul(p, a, out=target).addcmul_(y * nc, r)


class EModification(UpdateLaw):
    r"""e-modification, :math:`\dot\theta = -\Gamma(\tilde y_{ad}\rho_f + \sigma|\tilde y_{ad}|\theta)`.

    The leakage scales with the training error, so it vanishes as :math:`\tilde y_{ad} \to 0`.
    Sampled exactly with :math:`\tilde y_{ad}` held (``integrator="exact"``): with
    :math:`x = \Gamma\sigma|\tilde y_{ad}|dt`,

    .. math::
        \theta^+ = e^{-x}\theta - \Gamma dt\,\frac{1-e^{-x}}{x}\,\tilde y_{ad}\rho_f,

    which is σ-modification with :math:`\sigma|\tilde y_{ad}|` in place of :math:`\sigma`.

    Parameters
    ----------
    gamma, gamma_v : float or sequence
        Adaptation gains; ``gamma_v`` defaults to ``gamma``.
    sigma : float or sequence
        Leakage gain :math:`\sigma \ge 0` (1/rad).
    integrator : {"exact", "euler"}
    """

    def __init__(self, gamma=100.0, sigma=0.5, gamma_v=None, integrator: str = "exact"):
        super().__init__(gamma, gamma_v, integrator)
        self.register_buffer("sigma", _column(sigma, "sigma"))
        self.euler = integrator == "euler"

    def extra_gains(self) -> list[torch.Tensor]:
        return [self.sigma]

    def step(self, params: list[torch.Tensor], y_ad: torch.Tensor, reg_f: list[torch.Tensor],
             out: torch.Tensor) -> list[torch.Tensor]:
        new: list[torch.Tensor] = []
        for i, (p, r) in enumerate(zip(params, reg_f)):
            gdt = self.gains(i) * self.dt
            x = gdt * self.sigma * y_ad.abs()
            if self.euler:
                a, c = 1.0 - x, gdt.expand_as(x)
            else:
                a = torch.exp(-x)
                c = gdt * torch.where(x > 1e-12, -torch.expm1(-x) / x.clamp_min(1e-300), 1.0 - 0.5 * x)
            target = out if i == 0 else p
            new.append(torch.mul(p, _like(a, p), out=target).addcmul_(_like(-c * y_ad, p), r))
        return new


class Projection(UpdateLaw):
    r"""Gradient law with a smooth projection, :math:`\dot\theta = \Gamma\,\mathrm{Proj}(\theta, -\tilde y_{ad}\rho_f)`.

    Pomet–Praly projection with :math:`f(\theta) = ((1+\epsilon)\|\theta\|^2 - \theta_{max}^2)/
    (\epsilon\,\theta_{max}^2)`: inside :math:`\|\theta\| \le \theta_{max}/\sqrt{1+\epsilon}` the law is
    the plain gradient; beyond it the outward component of the update is removed in proportion
    to :math:`f`, all of it at :math:`\|\theta\| = \theta_{max}`:

    .. math::
        \mathrm{Proj}(\theta, y) = y - f(\theta)\,\frac{\nabla f\,\nabla f^T}{\|\nabla f\|^2}\,y
        \quad\text{if } f > 0 \text{ and } y^T\nabla f > 0, \text{ else } y.

    In discrete time a step can still leave the ball by :math:`O(dt)`; the step is then scaled
    back radially onto :math:`\|\theta\| = (1 - 10^{-6})\,\theta_{max}`, so the bound holds at
    every sample exactly, rounding included, whatever the gains. Norms are per batch member over each parameter.

    Parameters
    ----------
    gamma, gamma_v : float or sequence
        Adaptation gains; ``gamma_v`` defaults to ``gamma``.
    w_max, v_max : float
        Bounds on :math:`\|\hat W\|` and on the norm of each other parameter (``v_max`` defaults
        to ``w_max``).
    epsilon : float
        Width of the band in which the projection acts.

    The gradient step is forward Euler; the radial scaling keeps it inside the bound.
    """

    def __init__(self, gamma=100.0, w_max: float = 1.0, gamma_v=None, v_max=None, epsilon: float = 0.1):
        super().__init__(gamma, gamma_v, "euler")
        if not w_max > 0 or (v_max is not None and not v_max > 0) or not epsilon > 0:
            raise ValueError(f"update_law: w_max={w_max}, v_max={v_max}, epsilon={epsilon} must be > 0")
        self.bounds = [float(w_max), float(w_max if v_max is None else v_max)]
        self.epsilon = float(epsilon)

    def step(self, params: list[torch.Tensor], y_ad: torch.Tensor, reg_f: list[torch.Tensor],
             out: torch.Tensor) -> list[torch.Tensor]:
        new: list[torch.Tensor] = []
        for i, (p, r) in enumerate(zip(params, reg_f)):
            bound = self.bounds[min(i, 1)]
            flat_p, flat_r = p.reshape(p.shape[0], -1), r.reshape(r.shape[0], -1)
            y = -(y_ad * flat_r)
            sq = (flat_p * flat_p).sum(1, keepdim=True)
            f = ((1.0 + self.epsilon) * sq - bound * bound) / (self.epsilon * bound * bound)
            outward = (y * flat_p).sum(1, keepdim=True)
            active = (f > 0) & (outward > 0)
            y = y - torch.where(active, f * outward / sq.clamp_min(1e-300), torch.zeros_like(f)) * flat_p
            nxt = flat_p + (self.gains(i) * self.dt) * y
            norm = torch.linalg.vector_norm(nxt, dim=1, keepdim=True)
            # onto a hair inside the bound, so that rounding cannot leave it
            nxt = nxt * torch.where(norm > bound, (1.0 - 1e-6) * bound / norm, torch.ones_like(norm))
            target = out if i == 0 else p
            new.append(target.copy_(nxt.view(p.shape)))
        return new
