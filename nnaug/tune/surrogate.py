r"""Smooth surrogates of the loop's two non-smooth laws, used while tuning only: the friction law of the plant
(:func:`nnaug.plant.residual_velocity`) and the actuator's saturation (eq. 33). A run of ``nnaug`` and the
evaluation of a tuned configuration use the true laws."""

from __future__ import annotations

import torch
from torch.nn import functional as F

from nnaug.interfaces import FrictionLaw
from nnaug.plant import CoulombStiction
from nnaug.rules import ConfigError

__all__ = ["smooth_friction", "smooth_clamp"]


def smooth_friction(law: FrictionLaw | None, smoothing: float):
    r"""The smoothed law of ``law``: :math:`v \mapsto v^+`, differentiable everywhere.

    For Coulomb + static friction with velocity levels :math:`v_c \le v_s` (:class:`~nnaug.plant.CoulombStiction`),
    the sign is a tanh and the stick/slip switch a logistic gate, both of width :math:`\epsilon = s\,v_s`
    (``smoothing`` :math:`s`):

    .. math::
        v^+ = \big(v - v_c \tanh(v/\epsilon)\big)\;
              \tfrac12\Big(1 + \tanh\frac{\sqrt{v^2+\epsilon^2} - v_s}{\epsilon}\Big)

    which tends to the true law as :math:`s \to 0`. None (no friction) stays None. Another law is refused:
    the surrogate is written for the built-in one.
    """
    if law is None:
        return None
    if not isinstance(law, CoulombStiction):
        raise ConfigError(f"plant: nnaug-tune smooths the friction law CoulombStiction only, not {type(law).__name__}")
    v_c, v_s = law.v_c_t, law.v_s_t
    eps = (smoothing * v_s).clamp_min(1e-300)

    def forward(v: torch.Tensor) -> torch.Tensor:
        slide = v - v_c * torch.tanh(v / eps)
        gate = 0.5 * (1.0 + torch.tanh((torch.sqrt(v * v + eps * eps) - v_s) / eps))
        return slide * gate

    return forward


def smooth_clamp(u: torch.Tensor, limit: float, smoothing: float) -> torch.Tensor:
    r"""A smooth saturation :math:`g_s(u)` of the control ``u`` at :math:`\pm\delta_0` (``limit``): the clamp with
    its two corners rounded over a width :math:`\epsilon = s\,\delta_0`,

    .. math::
        g_s(u) = u - \epsilon\,\mathrm{softplus}\big((u - \delta_0)/\epsilon\big)
                   + \epsilon\,\mathrm{softplus}\big((-u - \delta_0)/\epsilon\big)

    equal to :math:`u` well inside the limits and to :math:`\pm\delta_0` well outside.
    """
    eps = smoothing * limit
    return u - eps * F.softplus((u - limit) / eps) + eps * F.softplus((-u - limit) / eps)
