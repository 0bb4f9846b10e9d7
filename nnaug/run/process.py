"""The process of a console script: the run's libraries loaded once with the cyclic garbage collector out of the
way, and an exit that does not collect what lives until the end.

Module objects are never garbage, yet each full collection walks every object loaded so far. With torch and
python-control that is millions of objects: the five full collections made while they load take 0.45 s of a
``nnaug experiment=fig7`` command, and the interpreter's collections as it exits 0.6-0.8 s
(``benchmarks/bench_fig7.py`` on the AMD EPYC).
"""

from __future__ import annotations

import contextlib
import gc
import sys

__all__ = ["libraries_loading", "exit_now"]


@contextlib.contextmanager
def libraries_loading():
    """The first import of a job's libraries (torch, python-control) with the collector paused, and what it
    loaded frozen after it (:func:`gc.freeze`), out of every later collection. Where torch is loaded already (a
    sweep's later jobs, a process that imported it first) or the collector is off, nothing changes: garbage a
    job leaves is never frozen."""
    first = "torch" not in sys.modules and gc.isenabled()
    if first:
        gc.disable()
    try:
        yield
    finally:
        if first:
            gc.freeze()
            gc.enable()


def exit_now(code: int) -> None:
    """``sys.exit(code)`` with every object still alive frozen, out of the collections the interpreter makes
    as it exits. The atexit functions (the log files' handlers) still run; a run's files are written and
    closed before its command exits (:mod:`nnaug.atomic`)."""
    gc.freeze()
    sys.exit(code)
