"""nnaug: neural-network adaptive augmentation of linear controllers (Calise, Yang & Craig 2004) in PyTorch.

The blocks of the loop are flat modules (:mod:`nnaug.plant`, :mod:`nnaug.linear`, :mod:`nnaug.features`,
:mod:`nnaug.approximators`, :mod:`nnaug.update_laws`, :mod:`nnaug.signals`, :mod:`nnaug.scenario`) with the
contracts of :mod:`nnaug.interfaces`; the simulation is :mod:`nnaug.sim`, a run :mod:`nnaug.run`, its outputs
:mod:`nnaug.sinks`, the console scripts :mod:`nnaug.cli` and :mod:`nnaug.reproduce`.
"""

__version__ = "0.2.0"
