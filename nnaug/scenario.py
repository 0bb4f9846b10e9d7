"""A scenario: command, disturbance and the schedule of the controller and the adaptive element."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


class Scenario(nn.Module):
    """The exogenous signals and switching times of one experiment.

    Parameters
    ----------
    command, disturbance : nn.Module
        Generators of :math:`y_c(t)` (rad) and :math:`V_d(t)` (V), see :mod:`nnaug.signals`.
    linear_on : float
        Time the linear controller switches on (s); before it the loop is open.
    adaptive_windows : sequence of [t0, t1]
        Intervals in which the adaptive element is on.
    phases : dict of name -> [t0, t1] or list of [t0, t1]
        Named intervals that the metrics are reported over.
    """

    def __init__(self, command: nn.Module, disturbance: nn.Module, linear_on: float = 0.0,
                 adaptive_windows: Sequence[Sequence[float]] = ((0.0, float("inf")),), phases=None):
        super().__init__()
        self.command, self.disturbance = command, disturbance
        self.linear_on = float(linear_on)
        self.adaptive_windows = [(float(a), float(b)) for a, b in adaptive_windows]
        self.phases = {name: _intervals(iv) for name, iv in (phases or {}).items()}

    def grid(self, dt: float, t_final: float) -> torch.Tensor:
        """Sample times ``k dt`` on ``[0, t_final)`` (float64)."""
        return torch.arange(round(t_final / dt), dtype=torch.float64) * dt

    def signals(self, t: torch.Tensor, adaptive: bool = True) -> dict[str, torch.Tensor]:
        """``y_c``, ``V_d`` and the schedule ``linear_on``, ``adaptive_on`` on the grid ``t``."""
        on = torch.zeros_like(t, dtype=torch.bool)
        if adaptive:
            for t0, t1 in self.adaptive_windows:
                on |= (t >= t0) & (t < t1)
        return {"y_c": self.command(t), "V_d": self.disturbance(t), "linear_on": t >= self.linear_on,
                "adaptive_on": on}


def _intervals(iv) -> list[tuple[float, float]]:
    if len(iv) == 2 and all(isinstance(x, (int, float)) for x in iv):
        return [(float(iv[0]), float(iv[1]))]
    return [(float(a), float(b)) for a, b in iv]
