"""An update law of one's own: sigma-modification with a dead zone on the training signal (docs/extending.md)."""

from typing import Annotated

import torch

from nnaug.rules import NONNEGATIVE, checked
from nnaug.update_laws import GAIN, SigmaModification


class DeadZone(SigmaModification):
    r"""σ-modification (31) that stops training while :math:`|\tilde y_{ad}| \le \epsilon`, so that noise and
    small residuals do not drive the weights:
    :math:`\dot\theta = -\Gamma(\tilde y_{ad}\rho_f\,[|\tilde y_{ad}| > \epsilon] + \sigma\theta)`.

    Parameters
    ----------
    gamma, sigma : float
        As :class:`nnaug.update_laws.SigmaModification`.
    dead_zone : float
        :math:`\epsilon` (rad).
    """

    @checked
    def __init__(self, gamma: GAIN = 100.0, sigma: GAIN = 0.5, dead_zone: Annotated[float, NONNEGATIVE] = 0.02):
        super().__init__(gamma, sigma)
        self.dead_zone = float(dead_zone)

    def step(self, params: list[torch.Tensor], y_ad: torch.Tensor, reg_f: list[torch.Tensor],
             out: torch.Tensor) -> list[torch.Tensor]:
        y = torch.where(y_ad.abs() > self.dead_zone, y_ad, torch.zeros_like(y_ad))
        new = [self.update(params[0], y, reg_f[0], 0, out)]
        for i in range(1, len(params)):
            new.append(self.update(params[i], y, reg_f[i], 1, params[i]))
        return new
