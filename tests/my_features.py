"""A feature map of one's own: the paper's delayed I/O window with past samples of the model error added
(docs/extending.md)."""

from typing import Annotated

from nnaug.features import DelayedIO
from nnaug.rules import POSITIVE, checked, integer


class WithModelError(DelayedIO):
    r""":math:`\eta` of (18) and ``n_e`` samples of the model error :math:`\tilde y = y_m - y`, ``delay`` apart.

    Parameters
    ----------
    n_e : int
        Samples of the model error.
    scale_e : float
        Estimated maximum of the model error (rad).
    """

    @checked
    def __init__(self, n_e: Annotated[int, integer(1, 100)] = 3, scale_e: Annotated[float, POSITIVE] = 0.05,
                 **delayed_io):
        super().__init__(**delayed_io)
        self.n_e, self.scale_e = n_e, scale_e

    def entries(self, dt: float) -> list[tuple[str, int, float]]:
        d = round(self.delay / dt)
        return super().entries(dt) + [("ytilde", i * d, self.scale_e) for i in range(self.n_e)]
