"""Delayed input/output features, eq. (18): the approximator's input vector eta."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


class DelayedIO(nn.Module):
    r"""Build :math:`\eta = [1,\; x_m^T,\; \bar u_d^T,\; \bar y_d^T]^T`, each entry divided by an
    estimate of its maximum (eq. 18).

    .. math::
        \bar u_d = [u(t-\delta t),\, u(t-\delta t-d),\, \dots], \qquad
        \bar y_d = [y(t),\, y(t-d),\, \dots]

    :math:`u` enters one sample :math:`\delta t` late, as in the paper, so that no fixed-point
    iteration is needed. The features are read from the loop's history of per-step signals: a
    window of rows ``(n_rows, B, width)`` in which column ``columns[name]`` holds signal ``name``
    and the last row is the present step.

    Parameters
    ----------
    n_u, n_y : int
        Number of delayed control and output samples (paper: 3 and 6).
    delay : float
        Delay :math:`d` between samples (s); a whole number of steps.
    scale_x_m : sequence of float
        Estimated maxima of the model state entries.
    scale_u, scale_y : float
        Estimated maxima of :math:`u` (V) and :math:`y` (rad).
    bias : bool
        Lead with the constant 1.
    """

    def __init__(
        self,
        n_u: int = 3,
        n_y: int = 6,
        delay: float = 0.1,
        scale_x_m: Sequence[float] = (0.5, 3.0),
        scale_u: float = 1.0,
        scale_y: float = 0.5,
        bias: bool = True,
    ):
        super().__init__()
        self.n_u, self.n_y, self.delay = int(n_u), int(n_y), float(delay)
        self.scale_x_m = [float(s) for s in scale_x_m]
        self.scale_u, self.scale_y, self.bias = float(scale_u), float(scale_y), bool(bias)

    @property
    def n_eta(self) -> int:
        return int(self.bias) + len(self.scale_x_m) + self.n_u + self.n_y

    @property
    def signals(self) -> list[str]:
        """The loop signals eta is made of, in the order the loop must hand them over."""
        return (["one"] if self.bias else []) + [f"x_m[{i}]" for i in range(len(self.scale_x_m))] + ["u_prev", "y"]

    def entries(self, dt: float) -> list[tuple[str, int, float]]:
        """``(signal, lag in steps, scale)`` of each entry of eta, in order.

        ``u_prev`` at lag ``j`` is :math:`u(t-\\delta t - j\\,dt)`.
        """
        d = round(self.delay / dt)
        if d < 1 or not math.isclose(d * dt, self.delay, rel_tol=1e-9, abs_tol=1e-12):
            raise ValueError(f"features.delay={self.delay}: must be a positive multiple of sim.dt={dt}")
        out = [("one", 0, 1.0)] if self.bias else []
        out += [(f"x_m[{i}]", 0, s) for i, s in enumerate(self.scale_x_m)]
        out += [("u_prev", i * d, self.scale_u) for i in range(self.n_u)]
        out += [("y", i * d, self.scale_y) for i in range(self.n_y)]
        return out

    def delay_line(self, dt: float, batch: int, dtype, device) -> DelayLine:
        """A delay line that holds the history eta needs, for one run."""
        return DelayLine(self.entries(dt), self.signals, batch, dtype, device)


class DelayLine:
    r"""The recent samples of the feature signals, kept so that eta is one matrix product.

    A window of lags that are multiples of ``d`` steps is stored as ``G`` (B, d, n_slots·w): the
    sample of step ``k`` goes to row ``k mod d``, slot ``(k // d) mod n_slots``. Row ``k mod d``
    then holds every lag that step ``k`` needs, in an order that rotates with the slot, so
    :math:`\eta = G_{k \bmod d}\, S_\text{slot}` with one selection-and-scaling matrix per slot.
    """

    def __init__(self, entries, signals, batch, dtype, device):
        lags = [lag for _, lag, _ in entries]
        self.d = math.gcd(*lags) or 1
        self.n_slots, w = max(lags) // self.d + 1, len(signals)
        self.G = torch.zeros(batch, self.d, self.n_slots * w, dtype=dtype, device=device)
        S = torch.zeros(self.n_slots, self.n_slots * w, len(entries), dtype=dtype, device=device)
        for slot in range(self.n_slots):
            for i, (name, lag, scale) in enumerate(entries):
                S[slot, ((slot - lag // self.d) % self.n_slots) * w + signals.index(name), i] = 1.0 / scale
        self.S = S.unbind(0)
        self.reach = max(lags)  # samples back from the present that eta reads
        self.rows = self.G.unbind(1)
        self.slots = [[row[:, s * w:(s + 1) * w] for s in range(self.n_slots)] for row in self.rows]

    def push(self, k: int, sample: torch.Tensor) -> None:
        """Store the signals of step ``k`` (B, w)."""
        self.slots[k % self.d][(k // self.d) % self.n_slots].copy_(sample)

    def eta(self, k: int) -> torch.Tensor:
        """Eta (B, n_eta) of step ``k``, once its signals are pushed."""
        return self.rows[k % self.d] @ self.S[(k // self.d) % self.n_slots]
