r"""The cost that ``nnaug-tune`` minimises, over an ensemble of plants (the members of a batch).

Each member :math:`b` contributes the rms of its error to the nominal loop over the tuning window
:math:`[t_0, t_1)` of :math:`n` samples, and the risk measure combines the members; a penalty on the weights
keeps :math:`\|\hat W\|` bounded:

.. math::
    e_b = \sqrt{\tfrac1n \textstyle\sum_k (y_b(k) - y_{nom,b}(k))^2}, \qquad
    J = \rho(e_1, \dots, e_B) + \lambda_W\,\tfrac{1}{Bn}\textstyle\sum_{b,k} \|\hat W_b(k)\|^2

with :math:`\rho` the mean, or the conditional value at risk :math:`\mathrm{CVaR}_\alpha`: the mean of the
:math:`\lceil \alpha B \rceil` largest :math:`e_b` (the worst fraction :math:`\alpha` of the ensemble;
:math:`\alpha = 1` is the mean). The same function gives the cost of a differentiable rollout
(:mod:`nnaug.tune.rollout`) and of a run of the true loop (:mod:`nnaug.sim.driver`).
"""

from __future__ import annotations

import math

import torch

__all__ = ["RISKS", "member_errors", "risk", "objective"]

#: the risk measures over the ensemble
RISKS = ("mean", "cvar")


def member_errors(y: torch.Tensor, y_nom: torch.Tensor) -> torch.Tensor:
    r""":math:`e_b`, the rms of :math:`y - y_{nom}` of each member (B,) over the samples of ``y``, ``y_nom`` (B, n)."""
    return ((y - y_nom) ** 2).mean(1).sqrt()


def risk(errors: torch.Tensor, kind: str, alpha: float) -> torch.Tensor:
    r""":math:`\rho(e)`: the mean of ``errors`` (B,), or (``cvar``) the mean of the :math:`\lceil\alpha B\rceil`
    largest."""
    if kind == "mean":
        return errors.mean()
    k = max(1, math.ceil(alpha * errors.numel() - 1e-9))
    return torch.topk(errors, k).values.mean()


def objective(y: torch.Tensor, y_nom: torch.Tensor, w_sq: torch.Tensor, kind: str, alpha: float,
              w_penalty: float) -> tuple[torch.Tensor, torch.Tensor]:
    r""":math:`J` of the window's ``y``, ``y_nom`` and :math:`\|\hat W\|^2` ``w_sq`` (each (B, n)), and the
    members' :math:`e_b`."""
    errors = member_errors(y, y_nom)
    return risk(errors, kind, alpha) + w_penalty * w_sq.mean(), errors
