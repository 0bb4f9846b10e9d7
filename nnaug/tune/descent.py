r"""The descent of ``nnaug-tune``: Adam on the logarithms of the tuned parameters, every iterate checked.

With :math:`\theta_i = \log p_i`, each step is

.. math::
    \theta^{+} = \theta - \text{lr}\;\hat m / (\sqrt{\hat v} + \epsilon), \qquad
    \nabla_\theta J = p \odot \nabla_p J

(Adam's moments :math:`\hat m, \hat v` of :math:`\nabla_\theta J`, by torch autograd through the smoothed loop),
so every parameter stays > 0 and the step is relative to its size. An iterate that is not admissible
(:meth:`nnaug.tune.problem.Problem.admissible`: the configuration's rules, the hard design checks, a stable
sampled law) is stepped back halfway to the last admissible one, up to :data:`STEPS_BACK` times, and the
descent stops there if none is found.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from nnaug.tune.problem import Problem

__all__ = ["Iterate", "descend", "STEPS_BACK"]

log = logging.getLogger(__name__)

#: halvings of a step towards the last admissible iterate before the descent stops
STEPS_BACK = 6


@dataclass
class Iterate:
    """Iterate ``i``: its ``values`` (key -> value), smoothed cost :math:`J`, members' errors, mean
    :math:`\\|\\hat W\\|^2`, gradient of :math:`J` in :math:`\\log p` and the member-seconds simulated so far."""

    i: int
    values: dict[str, float]
    J: float
    errors: list[float]
    w_sq: float
    grad: dict[str, float] = field(default_factory=dict)
    member_seconds: float = 0.0
    steps_back: int = 0


def descend(problem: Problem, on_iterate: Callable[[Iterate], None] | None = None,
            stop: Callable[[], bool] | None = None) -> tuple[list[Iterate], str | None]:
    """``tune.iterations`` steps of Adam from the configuration's values; every iterate (none with 0 iterations;
    no step after the last), and why the descent stopped early (None if it did not)."""
    keys, spec = problem.params, problem.spec
    theta = torch.tensor([math.log(problem.nominal[k]) for k in keys], dtype=problem.dtype, requires_grad=True)
    opt = torch.optim.Adam([theta], lr=spec["lr"])
    spent, history, why, back = problem.member_seconds_prefix, [], None, 0
    for i in range(spec["iterations"] + 1 if spec["iterations"] else 0):
        p = theta.exp()
        cost = problem.cost({k: p[j] for j, k in enumerate(keys)})
        values = {k: float(p[j].detach()) for j, k in enumerate(keys)}
        if not math.isfinite(float(cost.J.detach())):
            why = f"the smoothed loop's cost is not finite at {values}"
            break
        opt.zero_grad()
        cost.J.backward()
        spent += problem.member_seconds_gradient
        grad = {k: float(theta.grad[j]) for j, k in enumerate(keys)}
        it = Iterate(i, values, float(cost.J.detach()), cost.errors.tolist(), cost.w_sq, grad, spent, back)
        history.append(it)
        log.info("iterate %d: J=%.6g %s", i, it.J, " ".join(f"{k}={v:.6g}" for k, v in values.items()))
        if on_iterate is not None:
            on_iterate(it)
        if i == spec["iterations"] or (stop is not None and stop()):
            break
        last = theta.detach().clone()
        opt.step()
        why, back = _step_back(problem, theta, last, keys)
        if why is not None:
            break
    return history, why


def _step_back(problem: Problem, theta: torch.Tensor, last: torch.Tensor, keys: list[str]) -> tuple[str | None, int]:
    """``theta`` moved halfway back to ``last`` until admissible; why not, after :data:`STEPS_BACK` halvings, and
    the halvings."""
    for back in range(STEPS_BACK + 1):
        why = problem.admissible({k: float(v) for k, v in zip(keys, theta.detach().exp())})
        if why is None:
            return None, back
        log.warning("iterate not admissible (%s): stepped back", why)
        with torch.no_grad():
            theta.copy_((theta + last) / 2)
    with torch.no_grad():
        theta.copy_(last)
    return f"no admissible step from the last iterate ({why})", STEPS_BACK
