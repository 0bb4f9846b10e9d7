"""Delayed input/output features, eq. (18): the approximator's input vector eta."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Annotated

import numpy as np
import torch

from nnaug.interfaces import Features
from nnaug.rules import BOOLEAN, POSITIVE, checked, integer, list_of, refuse

__all__ = ["DelayedIO", "DelayLine", "MAX_WINDOW"]

#: most delayed samples of each signal in eta
MAX_WINDOW = 1000


class DelayedIO(Features):
    r"""Build :math:`\eta = [1,\; x_m^T,\; \bar u_d^T,\; \bar y_d^T]^T`, each entry divided by an
    estimate of its maximum (eq. 18).

    .. math::
        \bar u_d = [u(t-\delta t),\, u(t-\delta t-d),\, \dots], \qquad
        \bar y_d = [y(t),\, y(t-d),\, \dots]

    :math:`u` enters one sample :math:`\delta t` late, as in the paper, so that no fixed-point
    iteration is needed.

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

    @checked
    def __init__(
        self,
        n_u: Annotated[int, integer(0, MAX_WINDOW)] = 3,
        n_y: Annotated[int, integer(0, MAX_WINDOW)] = 6,
        delay: Annotated[float, POSITIVE] = 0.1,
        scale_x_m: Annotated[Sequence[float], list_of(POSITIVE)] = (0.5, 3.0),
        scale_u: Annotated[float, POSITIVE] = 1.0,
        scale_y: Annotated[float, POSITIVE] = 0.5,
        bias: Annotated[bool, BOOLEAN] = True,
    ):
        super().__init__()
        self.n_u, self.n_y, self.delay = int(n_u), int(n_y), float(delay)
        self.scale_x_m = [float(s) for s in scale_x_m]
        self.scale_u, self.scale_y, self.bias = float(scale_u), float(scale_y), bool(bias)
        if not (self.bias or self.scale_x_m or self.n_u or self.n_y):
            raise refuse("features.n_y", n_y, "must leave eta at least one entry (features.n_u, features.bias and "
                                              "features.scale_x_m give none)")

    def entries(self, dt: float) -> list[tuple[str, int, float]]:
        """``(signal, lag in steps, scale)`` of each entry of eta, in order.

        ``u_prev`` at lag ``j`` is :math:`u(t-\\delta t - j\\,dt)`.
        """
        d = round(self.delay / dt)
        if d < 1 or not math.isclose(d * dt, self.delay, rel_tol=1e-9, abs_tol=1e-12):
            raise refuse("features.delay", self.delay, f"must be a positive multiple of sim.dt={dt:g}")
        out = [("one", 0, 1.0)] if self.bias else []
        out += [(f"x_m[{i}]", 0, s) for i, s in enumerate(self.scale_x_m)]
        out += [("u_prev", i * d, self.scale_u) for i in range(self.n_u)]
        out += [("y", i * d, self.scale_y) for i in range(self.n_y)]
        return out


class DelayLine:
    r"""The recent samples of the signals of :math:`\eta`, kept so that :math:`\eta` is one matrix product.

    ``entries`` are those of :meth:`nnaug.interfaces.Features.entries`, ``signals`` the signals they read,
    in the order a sample of them is pushed.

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
        S = np.zeros((self.n_slots, self.n_slots * w, len(entries)))  # filled in numpy: ~50x faster than by element
        for slot in range(self.n_slots):
            for i, (name, lag, scale) in enumerate(entries):
                S[slot, ((slot - lag // self.d) % self.n_slots) * w + signals.index(name), i] = 1.0 / scale
        self.S = torch.as_tensor(S).to(dtype=dtype, device=device).unbind(0)
        self.reach = max(lags)  # samples back from the present that eta reads
        self.w = w

    @functools.cached_property
    def rows(self) -> tuple[torch.Tensor, ...]:
        """The views of ``G``'s rows (B, n_slots·w), made when torch steps the loop (the native kernel uses ``G``)."""
        return self.G.unbind(1)

    @functools.cached_property
    def slots(self) -> list[list[torch.Tensor]]:
        """The views of each row's slots (B, w)."""
        return [[row[:, s * self.w:(s + 1) * self.w] for s in range(self.n_slots)] for row in self.rows]

    def push(self, k: int, sample: torch.Tensor) -> None:
        """Store the signals of step ``k`` (B, w)."""
        self.slots[k % self.d][(k // self.d) % self.n_slots].copy_(sample)

    def eta(self, k: int) -> torch.Tensor:
        """Eta (B, n_eta) of step ``k``, once its signals are pushed."""
        return self.rows[k % self.d] @ self.S[(k // self.d) % self.n_slots]
