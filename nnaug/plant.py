"""Three-disk torsional pendulum (ECP Model 205), eq. (53), with stiction on the driven disk."""


from collections.abc import Sequence

import control as ct
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

INTEGRATORS = ("rk4", "zoh")


def residual_velocity(v: torch.Tensor, v_c: float, v_s: float, out: torch.Tensor | None = None) -> torch.Tensor:
    r"""Velocity left at the end of a step by a Coulomb + static friction law (velocity level).

    ``v`` is the velocity the disk would reach without friction, and :math:`v_c`, :math:`v_s` are
    the velocity changes that the Coulomb level :math:`f_c` and the static level :math:`f_s \ge f_c`
    can make in one step. The disk sticks (ends at rest) when the torque that stops it is within
    the static level, and otherwise slides against Coulomb friction:

    .. math::
        v^+ = \begin{cases} 0 & |v| \le v_s \\ v - v_c\,\mathrm{sign}(v) & |v| > v_s \end{cases}
        \;=\; \mathrm{hardshrink}(\mathrm{softshrink}(v, v_c),\, v_s - v_c)

    The friction torque is proportional to :math:`v^+ - v`, so a disk at rest stays at rest under
    any torque below :math:`f_s`. With ``out`` (which may be ``v``), :math:`v^+` is written there.
    """
    if out is None:
        return F.hardshrink(F.softshrink(v, v_c), v_s - v_c)
    return torch.hardshrink(F.softshrink(v, v_c), v_s - v_c, out=out)


def residual_velocity_batched(v: torch.Tensor, v_c: torch.Tensor, v_s: torch.Tensor,
                              out: torch.Tensor | None = None) -> torch.Tensor:
    """:func:`residual_velocity` with per-member levels ``v_c``, ``v_s`` (B, 1)."""
    if out is None:
        return torch.where(v.abs() > v_s, v - v_c * torch.sign(v), torch.zeros_like(v))
    return torch.where(v.abs() > v_s, v - v_c * torch.sign(v), torch.zeros_like(v), out=out)


class TorsionalPendulum(nn.Module):
    r"""Plant (53): a chain disk 1 –K– disk 2 –K– disk 3.

    .. math::
        J_1\ddot\theta_1 + B\dot\theta_1 + K(\theta_1-\theta_2) &= K_d V_d \\
        J_2\ddot\theta_2 + B\dot\theta_2 - K\theta_1 + 2K\theta_2 - K\theta_3 &= 0 \\
        J_3\ddot\theta_3 + B\dot\theta_3 - K(\theta_2-\theta_3) &= K_{vt}\,\delta + f

    State :math:`x = [\theta_1, \theta_2, \theta_3, \dot\theta_1, \dot\theta_2, \dot\theta_3]`,
    inputs ``delta`` (V), ``V_d`` (V) and the friction torque ``f`` on disk 3 (N·m), output the angle
    of disk ``output_disk`` (rad). Friction follows :func:`residual_velocity`, evaluated once a
    step and held, so one step of the plant is a fixed linear map plus the friction column.

    Parameters
    ----------
    J : float or sequence of 3 floats
        Disk inertias (kg·m²); a scalar means three equal disks.
    K, B : float
        Shaft stiffness (N·m/rad) and viscous damping of each disk (N·m·s/rad).
    K_vt, K_d : float
        Control and disturbance gains (N·m/V).
    coulomb, stiction : float or sequence of float
        Sliding and static friction levels on disk 3 (N·m), ``stiction >= coulomb``; one value
        per batch member if sequences.
    output_disk : int
        Regulated output: 3 (collocated) or 2 (middle disk).
    integrator : {"rk4", "zoh"}
        Fixed-step integrator of one sample with the inputs held: classical RK4, or the exact
        matrix exponential.
    """

    def __init__(
        self,
        J: float | Sequence[float] = 0.010381,
        K: float = 2.6574,
        B: float = 0.0018540,
        K_vt: float = 0.42,
        K_d: float = 0.05,
        coulomb: float | Sequence[float] = 0.006,
        stiction: float | Sequence[float] = 0.008,
        output_disk: int = 3,
        integrator: str = "rk4",
    ):
        super().__init__()
        J = [float(J)] * 3 if np.isscalar(J) else [float(j) for j in J]
        self.J, self.K, self.B = J, float(K), float(B)
        self.K_vt, self.K_d = float(K_vt), float(K_d)
        self.coulomb, self.stiction = np.broadcast_arrays(np.asarray(coulomb, float), np.asarray(stiction, float))
        if self.coulomb.ndim > 1 or not (0.0 <= self.coulomb).all() or not (self.coulomb <= self.stiction).all():
            raise ValueError(f"plant.stiction={stiction}, plant.coulomb={coulomb}: need 0 <= coulomb <= stiction")
        self.output_disk = int(output_disk)
        self.integrator = integrator

    @property
    def has_friction(self) -> bool:
        return bool((self.stiction > 0.0).any())  # stiction >= coulomb >= 0

    @property
    def members(self) -> int:
        """Batch members with their own friction levels (1: all share them)."""
        return self.coulomb.size

    #: index of disk 3's velocity in the state, where friction acts
    omega_index = 5

    def continuous(self) -> ct.StateSpace:
        """Continuous-time linear part of (53) as a python-control system (``f`` as an input)."""
        J1, J2, J3 = self.J
        K, B = self.K, self.B
        stiffness = K * np.array([[1.0, -1.0, 0.0], [-1.0, 2.0, -1.0], [0.0, -1.0, 1.0]])
        Jinv = np.diag([1 / J1, 1 / J2, 1 / J3])
        A = np.block([[np.zeros((3, 3)), np.eye(3)], [-Jinv @ stiffness, -B * Jinv]])
        Bm = np.zeros((6, 3))
        Bm[5, 0] = self.K_vt / J3
        Bm[3, 1] = self.K_d / J1
        Bm[5, 2] = 1.0 / J3
        C = np.zeros((1, 6))
        C[0, self.output_disk - 1] = 1.0
        return ct.ss(A, Bm, C, 0, inputs=["delta", "V_d", "f"], outputs=["y"], name="plant")

    def discrete(self, dt: float) -> ct.StateSpace:
        r"""One sample of the plant with its inputs held.

        ``zoh``: :math:`\Phi = e^{A h}` (python-control ``c2d``). ``rk4``: the RK4 step of
        :math:`\dot x = Ax + Bw` with :math:`w` held, :math:`\Phi = \sum_{i=0}^{4} (Ah)^i/i!`,
        :math:`\Gamma = h\sum_{i=0}^{3} (Ah)^i/(i+1)!\,B`.
        """
        sysc = self.continuous()
        if self.integrator == "zoh":
            return ct.c2d(sysc, dt, "zoh", name="plant")
        if self.integrator != "rk4":
            raise ValueError(f"plant.integrator={self.integrator!r}: allowed {INTEGRATORS}")
        Ah = sysc.A * dt
        term, phi, gam = np.eye(6), np.eye(6), np.eye(6)
        for i in range(1, 5):
            term = term @ Ah / i
            phi = phi + term
            if i < 4:
                gam = gam + term / (i + 1)
        return ct.ss(phi, dt * gam @ sysc.B, sysc.C, sysc.D, dt, inputs=sysc.input_labels,
                     outputs=sysc.output_labels, name="plant")
