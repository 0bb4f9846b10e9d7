"""The linear blocks of the method, each defined once as a python-control system.

Every block here is continuous-time; :func:`discretise` samples it exactly (ZOH) for the loop.
"""


from collections.abc import Sequence

import control as ct
import numpy as np
import torch
from torch import nn


def plant_model(K_n: float = 13.49, c: float = 0.1786) -> ct.StateSpace:
    r"""Plant model (55), :math:`y_m/u = K_n/(s(s+c))`, in the state :math:`x_m = [y_m, \dot y_m]`.

    Outputs ``y_m`` and the model state ``x_m[0]``, ``x_m[1]`` (an input of the approximator).
    """
    A = [[0.0, 1.0], [0.0, -c]]
    B = [[0.0], [K_n]]
    C = [[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
    return ct.ss(A, B, C, 0, inputs=["u_m"], outputs=["y_m", "x_m[0]", "x_m[1]"], name="model")


def relative_degree(sys: ct.StateSpace) -> tuple[int, float]:
    r"""Relative degree :math:`r` and :math:`D_r = C A^{r-1} B` of a SISO model (eq. 6)."""
    C, A, B = sys.C[:1], sys.A, sys.B[:, :1]
    Ak = np.eye(A.shape[0])
    for r in range(1, A.shape[0] + 1):
        D_r = float((C @ Ak @ B).item())
        if abs(D_r) > 1e-12:
            return r, D_r
        Ak = Ak @ A
    raise ValueError("the plant model has no relative degree: C A^k B = 0 for every k")


def lead_controller(K1: float = 0.67, a1: float = 4.8, b1: float = 0.1786) -> ct.StateSpace:
    r"""Lead compensator (57), :math:`u_{lc} = K_1 (s+b_1)/(s+a_1)\,e`."""
    return ct.tf2ss(ct.tf([K1, K1 * b1], [1.0, a1]), inputs=["e"], outputs=["u_lc"], name="lead")


def error_compensator(
    num_dc: Sequence[float] = (427.0, 427.0 * 3.44),
    num_ad: Sequence[float] = (40.0, 200.0),
    den: Sequence[float] = (1.0, 42.6),
) -> list[ct.StateSpace]:
    r"""Error compensator (15)/(58): :math:`\nu_{dc} = N_{dc}/D_{dc}\,\tilde y`, :math:`\tilde y_{ad} = N_{ad}/D_{dc}\,\tilde y`.

    Returned as two SISO realisations sharing the input ``ytilde`` (outputs ``nu_dc`` and
    ``y_ad``); python-control realises a single-input, two-output transfer function only with
    slycot.
    """
    return [
        ct.tf2ss(ct.tf(list(num_dc), list(den)), inputs=["ytilde"], outputs=["nu_dc"], name="comp_dc"),
        ct.tf2ss(ct.tf(list(num_ad), list(den)), inputs=["ytilde"], outputs=["y_ad"], name="comp_ad"),
    ]


def spr_filter(T: Sequence[float] = (1.0, 1.0)) -> ct.StateSpace:
    r"""SPR filter (29), :math:`\phi_f = T^{-1}(s)\,\phi`, for a Hurwitz polynomial ``T``."""
    return ct.tf2ss(ct.tf([1.0], list(T)), inputs=["phi"], outputs=["phi_f"], name="spr")


def nominal_loop(model: ct.StateSpace, controller: ct.StateSpace) -> ct.StateSpace:
    r"""Nominal closed loop (8): the plant model under the linear controller, :math:`y_c \to y_{nom}`."""
    loop = ct.feedback(ct.series(controller, model[0, 0]), 1)
    return ct.ss(loop.A, loop.B, loop.C, loop.D, inputs=["y_c"], outputs=["y_nom"], name="nominal")


def discretise(sys: ct.StateSpace, dt: float) -> ct.StateSpace:
    """Exact zero-order-hold sampling (python-control ``c2d``), keeping names and signals."""
    return ct.c2d(sys, dt, "zoh", name=sys.name)


class ColumnFilter(nn.Module):
    r"""A sampled, strictly proper SISO filter applied to each of ``m`` signals at once.

    State ``z`` (B, n, ...) for signals (B, ...); for a first-order filter (B, ...), scaled so that
    the output is the state.

    .. math::
        z^+ = A z + B u, \qquad y = C z
    """

    def __init__(self, sys: ct.StateSpace):
        super().__init__()
        A, B, C, D = (np.asarray(getattr(sys, n), dtype=float) for n in "ABCD")
        if np.any(D != 0):
            raise ValueError(f"{sys.name}: the filter must be strictly proper")
        self.order = A.shape[0]
        if self.order == 1:
            self.a, self.b = float(A[0, 0]), float(B[0, 0] * C[0, 0])
            self.unit_gain = abs(self.a + self.b - 1.0) < 1e-12  # then z+ = z + b (u - z)
        for name, value in zip("ABC", (A, B, C)):
            self.register_buffer(name, torch.as_tensor(value))

    def initial(self, like: torch.Tensor) -> torch.Tensor:
        """Zero state for filtering signals shaped like ``like`` (B, ...)."""
        if self.order == 1:
            return torch.zeros_like(like)
        return like.new_zeros([like.shape[0], self.order] + list(like.shape[1:]))

    def output(self, z: torch.Tensor) -> torch.Tensor:
        """Filtered signals, shaped like the input."""
        if self.order == 1:
            return z
        return (self.C @ z.flatten(2)).view([z.shape[0]] + list(z.shape[2:]))

    def step(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Next state for the input ``u`` (B, ...); in place for a first-order filter."""
        if self.order == 1:
            return z.lerp_(u, self.b) if self.unit_gain else z.mul_(self.a).add_(u, alpha=self.b)
        return torch.addcmul(self.A @ z.flatten(2), self.B, u.reshape(u.shape[0], 1, -1)).view(z.shape)
