"""How the stepper (:class:`nnaug.sim.stepper.Stepper`) runs: compiled by TorchScript, or as plain Python."""

from __future__ import annotations

import contextlib
import logging
import warnings

import torch

__all__ = ["ENGINES", "compiled"]

log = logging.getLogger(__name__)

#: ``torchscript``: compiled by TorchScript where it can be, else plain Python with a warning; ``eager``:
#: plain Python, the reference
ENGINES = ("torchscript", "eager")


def _set_fusion_strategy(strategy: list[tuple[str, int]]) -> list[tuple[str, int]]:
    """TorchScript's fusion strategy (deprecated upstream with TorchScript); returns the previous one."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return torch.jit.set_fusion_strategy(strategy)


def _script(stepper):
    """The stepper compiled by TorchScript, or as it is, with a one-line warning, when it does not compile."""
    try:
        with warnings.catch_warnings():  # deprecated upstream, still the fastest option here
            warnings.simplefilter("ignore", DeprecationWarning)
            return torch.jit.script(stepper)
    except Exception as err:  # a user's part that TorchScript cannot compile still runs
        reason = next((line.strip() for line in str(err).splitlines() if line.strip()), type(err).__name__)
        log.warning("running the loop uncompiled: TorchScript failed (%s)", reason)
        return stepper


@contextlib.contextmanager
def compiled(stepper, views, engine: str):
    """The stepper with a run's ``views`` bound (:meth:`~nnaug.sim.stepper.Stepper.bind`), ready to call
    as ``engine`` says; the views are released after.

    TorchScript's fuser is off meanwhile: it finds nothing to fuse here, and trying cost ~0.1 s on the
    first run of a process."""
    stepper.bind(*views)
    strategy = _set_fusion_strategy([("STATIC", 0), ("DYNAMIC", 0)])
    try:
        yield _script(stepper) if engine == "torchscript" else stepper
    finally:
        _set_fusion_strategy(strategy)
        stepper.release()
