"""The process of a console script: the run's libraries loaded once with the cyclic garbage collector out of the
way.

Module objects are never garbage, yet each full collection walks every object loaded so far. With torch and
python-control that is millions of objects: on the AMD EPYC the four full collections made while they load took
0.37-0.51 s, and the interpreter's end 0.78-1.04 s; frozen (:func:`gc.freeze`), none is made and the end takes
0.16-0.24 s (``benchmarks/bench_fig7.py``, its ``import_floor`` and ``import_floor_paused`` lines).
"""

from __future__ import annotations

import contextlib
import gc
import sys

__all__ = ["libraries_loading"]


@contextlib.contextmanager
def libraries_loading():
    """The first import of a job's libraries (torch, python-control) with the collector paused, and what it
    loaded frozen after it, out of every later collection, the exit's included. Where torch is loaded already
    (a sweep's later jobs, a process that imported it first) or the collector is off, nothing changes: garbage
    a job leaves is never frozen."""
    first = "torch" not in sys.modules and gc.isenabled()
    if first:
        gc.disable()
    try:
        yield
    finally:
        if first:
            gc.freeze()
            gc.enable()
