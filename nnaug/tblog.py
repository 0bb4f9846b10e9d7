"""TensorBoard logging of a run: one event folder, ``<run dir>/tb``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from torch.utils.tensorboard import SummaryWriter

#: logged scalars, tag -> trajectory key
SCALARS = {"signals/y": "y", "signals/y_m": "y_m", "signals/y_c": "y_c", "signals/y_nom": "y_nom",
           "errors/ytilde": "ytilde", "errors/y_ad": "y_ad", "control/u": "u", "control/delta": "delta",
           "control/u_h": "u_h", "control/nu_ad": "nu_ad", "control/nu_dc": "nu_dc", "weights/w_norm": "w_norm"}


def open_writer(run_dir: Path) -> SummaryWriter:
    return SummaryWriter(log_dir=str(run_dir / "tb"))


def log_trajectory(writer: SummaryWriter, sig: dict[str, np.ndarray], dt: float, every: float) -> None:
    """Scalars every ``every`` seconds of simulated time; the step is the sample index.

    A batch of B members logs each member under ``member_<i>/``.
    """
    stride = max(1, round(every / dt))
    t = sig["t"]
    steps = np.round(t / dt).astype(np.int64)
    idx = np.arange(0, len(t), stride)
    for tag, key in SCALARS.items():
        x = np.atleast_2d(sig[key])
        for b, row in enumerate(x):
            name = tag if x.shape[0] == 1 else f"member_{b}/{tag}"
            for i in idx:
                writer.add_scalar(name, float(row[i]), int(steps[i]), walltime=float(t[i]))
